"""Ledger peer processes (layer 3: hashgraph consensus, Kademlia DHT, audit log, ZK proofs).

Not implemented yet: this package is a placeholder in the layout; it arrives with issue 5.
"""
