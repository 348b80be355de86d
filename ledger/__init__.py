"""Layer 3 (issue 5), in progress: the pure parts exist and are tested (RFC 9162 Merkle
log, Pedersen commitments and range proofs on ristretto255, BEP 44-style signed records,
Kademlia routing and iterative lookup, the hashgraph consensus core). Not yet: the ledger
peer process with network gossip, the DHT over the network, co-signed tree heads, the
audit CLI, and their wiring into ``hfgat run``.
"""
