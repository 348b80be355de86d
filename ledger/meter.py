"""What a ledger peer counts of its traffic and its faults: bytes sent per kind (every put
goes through ``Meter.send``), messages dropped for failing their schema per key, and
unexpected exceptions per receive path (a bug: printed as well)."""

from __future__ import annotations

import functools
import sys
import threading


class Meter:
    def __init__(self, index: int, lock: threading.Lock) -> None:
        self.index, self.lock = index, lock
        self.bytes_sent: dict[str, int] = {}
        self.malformed = 0
        """messages dropped for failing their schema, and events the hashgraph refused (bad
        signature, wrong position): by key in malformed_by_key (the peer's results add the
        DHT's)"""
        self.malformed_by_key = {"events": 0, "sync": 0, "sth": 0, "store": 0, "submit": 0, "alive": 0,
                                 "events_refused": 0}
        self.callback_errors: dict[str, int] = {}
        """unexpected exceptions caught on a receive path, by where and kind (a bug: each is
        printed); none should ever occur"""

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

    def unexpected(self, where: str, exc: Exception) -> None:
        """An exception a receive path did not expect (a bug): counted and printed (the
        first few of each kind), and the peer goes on."""
        what = f"{where}: {type(exc).__name__}"
        with self.lock:
            n = self.callback_errors[what] = self.callback_errors.get(what, 0) + 1
        if n <= 3:
            print(f"ledger {self.index}: unexpected {what}: {str(exc)[:200]}", file=sys.stderr)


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
                self.meter.unexpected(where, exc)
        return run
    return wrap
