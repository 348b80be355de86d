"""Receive paths that cannot raise: an exception a callback did not expect (a bug, or an
input no check foresaw) drops that message, is counted by where and what it was, and is
printed for the first few of each kind; the process goes on."""

from __future__ import annotations

import sys
import threading
from collections import Counter
from typing import Callable

PRINTED = 3
"""how many of each kind of unexpected exception are printed"""


class CallbackErrors:
    """Per receive path and exception type (``"<where>: <Type>"``), how many times a
    callback raised."""

    def __init__(self, who: str) -> None:
        self.who = who
        self.counts: Counter = Counter()
        self._lock = threading.Lock()

    def count(self, where: str, exc: Exception) -> None:
        what = f"{where}: {type(exc).__name__}"
        with self._lock:
            self.counts[what] += 1
            n = self.counts[what]
        if n <= PRINTED:
            print(f"{self.who}: {what}: dropped a message that raised: {str(exc)[:200]}", file=sys.stderr, flush=True)

    def guard(self, where: str, fn: Callable) -> Callable:
        """``fn`` as a callback that never raises."""
        def callback(*args):
            try:
                fn(*args)
            except Exception as exc:  # the message is dropped; the process must go on
                self.count(where, exc)
        return callback

    @property
    def total(self) -> int:
        return sum(self.counts.values())
