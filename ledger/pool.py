"""A ledger peer's submission pool: the decisions it holds until they go into an event.
Its own (submitted through it on ``ledger/submit/<i>``, checked against the regions'
authority keys) wait for its next event; in relay, a small decision submitted while a
chain runs is also pushed to every member, and whichever member the chain names next
puts it into its event (``pooled``), so it need not wait for the chain to name its own
peer."""

from __future__ import annotations

import time
from typing import Callable

from hfgat.decisions import authorize
from hfgat.errors import WireError
from hfgat.ledger_wire import MAX_EVENT_TXS, Event


MAX_PENDING = 2000
"""decisions waiting here for an event of this peer (more are dropped and counted); the
graph's transactions not yet ordered are remembered up to 4 times this many"""
POOL_MAX = 1000
"""decisions pooled from other members at most"""
POOL_S = 5.0
"""a pooled decision is dropped after this long (its own peer still holds it)"""


class SubmissionPool:
    def __init__(self, authorities: list[bytes] | None, base: str) -> None:
        """``authorities``: per region, the key its decisions must be signed with (None:
        every decision is taken); ``base``: the run's key prefix they are signed under."""
        self.authorities, self.base = authorities, base
        self.pending: list[bytes] = []
        """decisions submitted through this peer, waiting for an event of it"""
        self.pending_since = 0.0
        """when the oldest decision still waiting for an event of this peer came"""
        self.pooled: dict[bytes, float] = {}
        """relay: decisions other peers took in while a chain ran (POOL_TX_BYTES), and when"""
        self.graph_txs: dict[bytes, None] = {}
        """the transactions of the events in the graph not yet ordered (a pooled copy of
        one is not taken again)"""
        self.submitted: dict[bytes, float] = {}
        """when each decision submitted here came (for its consensus latency)"""
        self.counts = {"submissions_unauthorized": 0, "submissions_ordered_already": 0, "submissions_dropped": 0}

    def authorized(self, tx: bytes) -> bool:
        """With ``authorities``: whether the region a decision concerns signed it (the
        callers count a refused one; it is never ordered); without, every decision is."""
        if self.authorities is None:
            return True
        try:
            authorize(tx, self.base, self.authorities)
            return True
        except WireError:
            return False

    def submit(self, tx: bytes, ordered_already: bool) -> bool:
        """A decision submitted through this peer (authorized): whether it was taken. One
        already ordered is not taken again (it would take effect once anyway), nor one
        beyond MAX_PENDING waiting here. (Under the lock.)"""
        if ordered_already:
            self.counts["submissions_ordered_already"] += 1
            return False
        if len(self.pending) >= MAX_PENDING:
            self.counts["submissions_dropped"] += 1
            return False
        if not self.pending:
            self.pending_since = time.monotonic()
        self.pending.append(tx)
        self.submitted.setdefault(tx, time.monotonic())
        return True

    def offer(self, tx: bytes, now: float, ordered: Callable[[bytes], bool]) -> None:
        """relay: a decision another member pushed to all while a chain ran. (Under the lock.)"""
        if tx in self.graph_txs or len(self.pooled) >= POOL_MAX or ordered(tx):
            return
        if self.authorized(tx):
            self.pooled.setdefault(tx, now)
        else:
            self.counts["submissions_unauthorized"] += 1

    def for_event(self, exclude: tuple[bytes, ...] = ()) -> tuple[tuple[bytes, ...], int]:
        """The transactions of this peer's next event, its own and pooled ones (``exclude``:
        those of the event it answers, not yet in the graph), and how many were pooled."""
        if exclude:
            self.pending = [t for t in self.pending if t not in exclude]
        txs = self.pending[:MAX_EVENT_TXS]
        self.pending = self.pending[MAX_EVENT_TXS:]
        self.expire()
        taken = 0
        for t in list(self.pooled):
            if len(txs) >= MAX_EVENT_TXS:
                break
            del self.pooled[t]
            if t not in exclude and t not in txs:
                txs.append(t)
                taken += 1
        return tuple(txs), taken

    def took(self, e: Event) -> None:
        """An event went into the graph: its transactions need no event of this peer."""
        for t in e.transactions:
            self.graph_txs[t] = None
            self.pooled.pop(t, None)
            if t in self.pending:
                self.pending.remove(t)
        while len(self.graph_txs) > 4 * MAX_PENDING:
            del self.graph_txs[next(iter(self.graph_txs))]

    def expire(self) -> None:
        """Drop the pooled decisions older than POOL_S (their own peer still holds them)."""
        if self.pooled:
            old = time.monotonic() - POOL_S
            for t in [t for t, at in self.pooled.items() if at < old]:
                del self.pooled[t]

    def any_pooled(self) -> bool:
        self.expire()
        return bool(self.pooled)

    def left_graph(self, tx: bytes) -> None:
        """A transaction of the graph was ordered."""
        self.graph_txs.pop(tx, None)

    def submitted_at(self, tx: bytes) -> float | None:
        """When a decision ordered now was submitted here (None: not here), forgotten."""
        return self.submitted.pop(tx, None)
