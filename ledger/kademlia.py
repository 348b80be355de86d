"""Kademlia (Maymounkov and Mazieres 2002) routing, our own: node ids bound to public
keys (id = SHA-256(public key), 256 bits), XOR distance, k-buckets (k = 20) with
least-recently-seen eviction, and the iterative lookup with alpha = 3 parallel queries.

The lookup is written against a ``find_node(peer, target) -> list[peer ids] | None``
callable, so the same code runs over the network (a peer that does not answer within
its per-RPC timeout returns None and is dropped: a silent peer is a normal outcome) and
in tests against an in-process table of nodes.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from typing import Callable

K = 20
ALPHA = 3
ID_BITS = 256


def node_id(public_key: bytes) -> int:
    """A node's id is bound to its Ed25519 public key: nobody chooses where they sit."""
    return int.from_bytes(hashlib.sha256(b"hfgat-node|" + public_key).digest(), "big")


def distance(a: int, b: int) -> int:
    return a ^ b


class RoutingTable:
    def __init__(self, me: int, k: int = K) -> None:
        self.me = me
        self.k = k
        self.buckets: list[OrderedDict[int, float]] = [OrderedDict() for _ in range(ID_BITS)]

    def _index(self, other: int) -> int:
        return (self.me ^ other).bit_length() - 1

    def seen(self, other: int, now: float = 0.0, alive: Callable[[int], bool] | None = None) -> bool:
        """Record contact with ``other``. A full bucket pings its least-recently-seen node
        (``alive``) and evicts it only if it does not answer. Returns True if stored."""
        if other == self.me:
            return False
        b = self.buckets[self._index(other)]
        if other in b:
            b.move_to_end(other)
            b[other] = now
            return True
        if len(b) < self.k:
            b[other] = now
            return True
        oldest = next(iter(b))
        if alive is not None and not alive(oldest):
            del b[oldest]
            b[other] = now
            return True
        b.move_to_end(oldest)
        return False

    def remove(self, other: int) -> None:
        if other != self.me:
            self.buckets[self._index(other)].pop(other, None)

    def closest(self, target: int, count: int | None = None) -> list[int]:
        count = count or self.k
        nodes = [n for b in self.buckets for n in b]
        return sorted(nodes, key=lambda n: n ^ target)[:count]

    def __len__(self) -> int:
        return sum(len(b) for b in self.buckets)


def iterative_find(table: RoutingTable, target: int, find_node: Callable[[int, int], list[int] | None],
                   k: int = K, alpha: int = ALPHA) -> tuple[list[int], int]:
    """The k closest live nodes to ``target`` and the number of query rounds it took.

    Each round queries the alpha closest candidates not yet queried; it ends when a round
    brings nothing closer than the best k known, after which the remaining unqueried of
    the best k are queried too (the paper's final step)."""
    shortlist = {n: False for n in table.closest(target, k)}  # node -> queried
    dead: set[int] = set()
    rounds = 0
    best_before = None
    final = False
    while True:
        cands = sorted((n for n, q in shortlist.items() if not q and n not in dead), key=lambda n: n ^ target)
        top = sorted((n for n in shortlist if n not in dead), key=lambda n: n ^ target)[:k]
        if final:
            batch = [n for n in cands if n in top]
        else:
            batch = cands[:alpha]
        if not batch:
            break
        rounds += 1
        for n in batch:
            shortlist[n] = True
            got = find_node(n, target)
            if got is None:
                dead.add(n)
                table.remove(n)
                continue
            table.seen(n)
            for m in got:
                if m != table.me and m not in shortlist:
                    shortlist[m] = False
        top = sorted((n for n in shortlist if n not in dead), key=lambda n: n ^ target)[:k]
        best = top[0] if top else None
        if best_before is not None and best is not None and (best ^ target) >= (best_before ^ target) and not final:
            final = True
        best_before = best
    result = sorted((n for n, q in shortlist.items() if q and n not in dead), key=lambda n: n ^ target)[:k]
    return result, rounds
