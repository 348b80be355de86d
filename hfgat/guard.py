"""Receive paths that cannot raise: a Zenoh callback wrapped so that an exception it did
not expect is counted and printed (one line), never raised into Zenoh's thread."""

from __future__ import annotations

import sys
import threading
from collections import Counter
from typing import Callable


class CallbackErrors:
    """Per receive path, how many times its callback raised (a bug or an input no check
    foresaw: either way the message is dropped and the process goes on)."""

    def __init__(self, who: str) -> None:
        self.who = who
        self.counts: Counter = Counter()
        self._lock = threading.Lock()

    def guard(self, where: str, fn: Callable) -> Callable:
        def callback(*args):
            try:
                fn(*args)
            except Exception as exc:  # the message is dropped; the process must go on
                with self._lock:
                    self.counts[where] += 1
                    first = self.counts[where] == 1
                if first:
                    print(f"{self.who}: {where}: dropped a message that raised {type(exc).__name__}: {exc}",
                          file=sys.stderr, flush=True)
        return callback

    @property
    def total(self) -> int:
        return sum(self.counts.values())
