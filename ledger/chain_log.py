"""The blockchain-logging baseline (the paper's comparison): the whole critical-event
record goes through consensus, as a decision ``chain <record>``, and every peer verifies
the ordered record (signature and proofs) and appends a block H(prev || H(record))
holding it to its hash chain."""

from __future__ import annotations

import hashlib
from typing import Callable

CHAIN_TX = b"chain "
"""the prefix of a decision that carries a record for the baseline"""


class ChainLog:
    def __init__(self, check: Callable[[bytes], object]) -> None:
        """``check(record)``: raises ValueError unless the record is valid."""
        self.check = check
        self.head = b"\x00" * 32
        self.blocks = 0
        self.stored_bytes = 0
        self.invalid = 0

    def ordered(self, tx: bytes) -> None:
        """An ordered decision: a block if it carries a record."""
        if tx.startswith(CHAIN_TX):
            self.append(tx[len(CHAIN_TX):])

    def append(self, raw: bytes) -> None:
        try:
            self.check(raw)
        except ValueError:
            self.invalid += 1
        self.head = hashlib.sha256(self.head + hashlib.sha256(raw).digest()).digest()
        self.blocks += 1
        self.stored_bytes += len(raw) + 64

    def results(self) -> dict:
        return {"blocks": self.blocks, "stored_bytes": self.stored_bytes, "head": self.head.hex()}
