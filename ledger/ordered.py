"""A ledger peer's ordered output on ``ledger/ordered/<i>``: each transaction of the
consensus order once (a decision submitted twice takes effect once), numbered and signed
(``hfgat.decisions.ordered_message``). A process acts on a decision once f + 1 peers
signed it at the same position (``hfgat.decisions.OrderedQuorum``)."""

from __future__ import annotations

import hashlib
from typing import Callable

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from hfgat.decisions import ordered_message

from .hashgraph import Hashgraph
from .meter import Meter
from .pool import SubmissionPool

MAX_ORDERED_AT = 100_000
"""transactions whose ordering time a peer reports at most"""


class OrderedOutput:
    def __init__(self, index: int, key: Ed25519PrivateKey, base: str, pub, meter: Meter, pool: SubmissionPool,
                 on_ordered: Callable[[bytes], None]) -> None:
        """``pub``: the publisher on ``ledger/ordered/<index>``; ``on_ordered(tx)``: each
        transaction published (the blockchain-logging baseline reads them)."""
        self.index, self.key, self.base, self.pub, self.meter = index, key, base, pub, meter
        self.pool, self.on_ordered = pool, on_ordered
        self.positions = 0
        """positions of the consensus order published so far"""
        self.published = 0
        """transactions published so far (the index of the next)"""
        self.seen: set[bytes] = set()
        """digests of the transactions published"""
        self.ordered_at: dict[str, float] = {}
        """transaction digest -> when this peer ordered it (CLOCK_MONOTONIC, shared by the
        processes of one host: benchmarks compare it across peers)"""
        self.latency_ms: list[float] = []
        """per decision submitted through this peer, from its submission to its order"""
        self.kinds: dict[str, int] = {}
        """transactions published, by their first word"""

    def seen_tx(self, tx: bytes) -> bool:
        """Whether ``tx`` was ordered already."""
        return hashlib.sha256(tx).digest() in self.seen

    def publish(self, hg: Hashgraph, now: float) -> list[bytes]:
        """Publish the transactions of the events ordered since the last call (under the
        lock); returns those events' hashes."""
        before, self.positions = self.positions, len(hg.order)
        new = hg.order[before:self.positions]
        for h in new:
            for tx in hg.nodes[h].ev.transactions:
                self.pool.left_graph(tx)
                digest = hashlib.sha256(tx).digest()
                if digest in self.seen:
                    continue  # the same decision submitted twice takes effect once
                self.seen.add(digest)
                if len(self.ordered_at) < MAX_ORDERED_AT:
                    self.ordered_at[digest.hex()[:24]] = round(now, 6)
                t0 = self.pool.submitted_at(tx)
                if t0 is not None:
                    self.latency_ms.append((now - t0) * 1000.0)
                self.meter.send(self.pub, ordered_message(self.key, self.base, self.index, self.published, tx),
                                "ordered")
                self.published += 1
                kind = tx.split(b" ", 1)[0].decode(errors="replace")[:24]
                self.kinds[kind] = self.kinds.get(kind, 0) + 1
                self.on_ordered(tx)
        return new
