"""Compliance proofs that the UAVs make and the ledger peers check: Pedersen commitments
and range proofs on ristretto255 (``compliance.zk``) and the signed critical-event entry
(``compliance.entry``). Pure functions; no process, no transport."""
