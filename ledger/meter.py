"""What a ledger peer counts of its traffic and its faults: bytes sent per kind (every put
goes through ``Meter.send``), messages dropped for failing their schema per key, and
unexpected exceptions per receive path (a bug: printed as well)."""

from __future__ import annotations

import functools
import threading

from hfgat.guard import CallbackErrors


class Meter:
    def __init__(self, index: int, lock: threading.Lock) -> None:
        self.index, self.lock = index, lock
        self.bytes_sent: dict[str, int] = {}
        self.malformed = 0
        """messages dropped for failing their schema, and events the hashgraph refused (bad
        signature, wrong position): by key in malformed_by_key (the peer's results add the
        DHT's)"""
        self.malformed_by_key = {"events": 0, "sync": 0, "sth": 0, "store": 0, "submit": 0, "alive": 0,
                                 "done": 0, "events_refused": 0}
        self.errors = CallbackErrors(f"ledger {index}")
        """unexpected exceptions caught on a receive path, by where and kind (a bug: the
        first few are printed); none should ever occur"""

    def send(self, pub, payload: bytes, kind: str, copies: int = 1) -> None:
        """Publish, counting the bytes per kind (the audit-overhead benchmark reads them);
        ``copies``: how many members the router delivers it to (a relayed event: all)."""
        pub.put(payload)
        self.bytes_sent[kind] = self.bytes_sent.get(kind, 0) + len(payload) * copies

    def malformed_message(self, key: str) -> None:
        """A message on ``key`` that failed its schema: dropped, and counted here."""
        with self.lock:
            self.count_malformed(key)

    def count_malformed(self, key: str) -> None:
        """(under the lock)"""
        self.malformed += 1
        self.malformed_by_key[key] += 1


def guarded(where: str):
    """A receive path (Zenoh callback, worker job, run-loop step) of an object with a
    ``meter`` that never raises: an unexpected exception is counted (``callback_errors``),
    printed, and the peer goes on."""
    def wrap(f):
        @functools.wraps(f)
        def run(self, *args, **kwargs):
            try:
                return f(self, *args, **kwargs)
            except Exception as exc:    # a bug, not bad input (that is WireError, counted as malformed)
                self.meter.errors.count(where, exc)
        return run
    return wrap
