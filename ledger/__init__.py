"""Layer 3: ledger peer processes (``ledger.peer``, composed of ``ledger.gossip``,
``ledger.gossiper``, ``ledger.pool``, ``ledger.ordered``, ``ledger.chain_log``,
``ledger.witnessed_log``, ``ledger.intake`` over the schemas of ``hfgat.ledger_wire``)
running hashgraph consensus (``ledger.hashgraph``) over Zenoh gossip for the swarm's
critical decisions, a Kademlia DHT of BEP 44-style signed records (``ledger.dht``,
``ledger.kademlia``; records and RPCs in ``hfgat.records`` and ``hfgat.dht_wire``), witnessed per-peer RFC 9162 audit logs
(``ledger.merkle``, ``ledger.audit``) and zero-knowledge compliance proofs on
ristretto255 (``compliance.zk``).
"""
