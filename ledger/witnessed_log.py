"""A ledger peer's witnessed log: its own RFC 9162 log of the critical events it took in,
its co-signed tree heads, and, as a witness, the last head it co-signed of every other
peer's log (traffic on ``ledger/sth/<i>``).

Each peer runs its own log, as a Certificate Transparency log operator does, and the
other peers witness it: a witness co-signs a tree head only if a consistency proof shows
it extends the last head it co-signed of that log. With fewer than 1/3 of the peers
faulty, no log can get two diverging histories co-signed by 2/3 each (two such quorums
share an honest witness, who signed only one line of history). No entry goes through
consensus: the record travels to one peer, into the DHT, and a tree head's signatures
are shared by every entry under it.
"""

from __future__ import annotations

import threading
import time
from typing import Callable

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from hfgat import ed25519
from hfgat.errors import WireError
from hfgat.ledger_wire import TreeHead, sth_message

from . import merkle
from .meter import Meter

STH_RETRY_S = 0.5
"""a log asks again after this long while short of 2/3 co-signatures (a request or an
answer was lost)"""


class WitnessedLog:
    def __init__(self, index: int, key: Ed25519PrivateKey, peer_pubs: list[bytes], pubs: dict, meter: Meter,
                 lock: threading.Lock, interval_s: float, on_cosigned: Callable[[int], None]) -> None:
        """``pubs``: a publisher on each other member's ``ledger/sth/<j>``;
        ``interval_s``: how often at most the log asks for a co-signed head;
        ``on_cosigned(size)``: a larger head got its co-signatures (under the lock)."""
        self.index, self.key, self.peer_pubs, self.pubs = index, key, peer_pubs, pubs
        self.peers = len(peer_pubs)
        self.meter, self.lock, self.interval_s, self.on_cosigned = meter, lock, interval_s, on_cosigned
        self.hashes: list[bytes] = []
        """the leaf hashes of the entries this peer took in from UAVs, in the order it took them"""
        self.roots: dict[int, bytes] = {}
        self.cosigs: dict[tuple[int, bytes], dict[int, bytes]] = {}
        self.cosigned: tuple[int, bytes, dict[int, bytes]] | None = None
        """the largest head co-signed by 2/3 of the members: (size, root, signatures by member)"""
        self.witness_last: dict[int, int] = {}
        """per witness, the last size of this log it co-signed (as far as this peer knows)"""
        self.witnessed: dict[int, tuple[int, bytes]] = {}
        """per other log, the last (size, root) this peer co-signed"""
        self.requested = (0, 0.0)
        """the size last asked to be co-signed, and when"""
        self.counts = {"sth_requests": 0, "sth_signed": 0, "sth_refused": 0, "sth_received": 0, "sth_rejected": 0,
                       "sth_conflicts": 0}

    def root(self, size: int) -> bytes | None:
        if size not in self.roots and 0 < size <= len(self.hashes):
            self.roots[size] = merkle.root_from_hashes(self.hashes[:size])
        return self.roots.get(size)

    def request(self, now_please: bool = False) -> None:
        """Ask the witnesses to co-sign this log's current head: at most every
        ``interval_s`` (entries batch up; ``now_please``: at once, when stopping), again
        after STH_RETRY_S while fewer than 2/3 have. Each witness that has not co-signed
        this head gets a request of its own with the consistency proof from the last head
        it co-signed (one request to all would carry every witness's proof to each)."""
        with self.lock:
            size, now = len(self.hashes), time.monotonic()
            last, when = self.requested
            wait = STH_RETRY_S if size == last else (0.0 if now_please else self.interval_s)
            if not size or (self.cosigned is not None and self.cosigned[0] >= size) or now - when < wait:
                return
            root, hashes = self.root(size), self.hashes[:size]
            signed = self.cosigs.get((size, root), {})
            sig = signed.get(self.index) or self.key.sign(sth_message(self.index, size, root))
            reqs = []
            for w in self.pubs:
                if w not in signed:
                    m = self.witness_last.get(w, 0)
                    proof = merkle.consistency_proof(m, hashes) if 0 < m < size else []
                    reqs.append((w, TreeHead.request(self.index, size, root, sig, [[w, m, proof]]).to_bytes()))
            self.requested = (size, now)
            self.counts["sth_requests"] += 1
            self.add_cosig(self.index, size, root, sig)
        for w, payload in reqs:
            self.meter.send(self.pubs[w], payload, "sth")

    def add_cosig(self, peer: int, size: int, root: bytes, sig: bytes) -> None:
        """A signature of this log's head (size, root) (under the lock)."""
        if self.root(size) != root:
            self.counts["sth_conflicts"] += 1   # a head this log never had
            return
        if peer != self.index:
            self.witness_last[peer] = max(self.witness_last.get(peer, 0), size)
        sigs = self.cosigs.setdefault((size, root), {})
        sigs[peer] = sig
        if 3 * len(sigs) >= 2 * self.peers:
            grown = self.cosigned is None or size > self.cosigned[0]
            if grown or (size == self.cosigned[0] and len(sigs) > len(self.cosigned[2])):
                self.cosigned = (size, root, dict(sigs))
            if grown:
                self.on_cosigned(size)
        if self.cosigned is not None:
            for key in [k for k in self.cosigs if k[0] < self.cosigned[0]]:
                del self.cosigs[key]

    def witness(self, log: int, size: int, root: bytes, proofs: list) -> None:
        """Another log's request: co-sign its head if it extends the last one this peer
        co-signed of it; otherwise say which that was (the log sends a proof from it)."""
        last, last_root = self.witnessed.get(log, (0, b""))
        mine = next((p for p in proofs if p[0] == self.index), None)
        if mine is None or size < last:
            ok = False
        elif size == last:
            ok = root == last_root
        elif last == 0:
            ok = mine[1] == 0
        else:
            try:
                ok = mine[1] == last and merkle.verify_consistency(last, size, last_root, root, list(mine[2]))
            except (TypeError, ValueError):      # a malformed proof
                ok = False
        if ok:
            self.witnessed[log] = (size, root)
            self.counts["sth_signed"] += 1
            msg = TreeHead.cosign(log, self.index, size, root, self.key.sign(sth_message(log, size, root))).to_bytes()
        else:
            self.counts["sth_refused"] += 1
            msg = TreeHead.nack(log, self.index, last, last_root).to_bytes()
        self.meter.send(self.pubs[log], msg, "sth")

    def on_sth(self, raw: bytes) -> None:
        """Tree-head traffic: a log's request ("req", signed by the log's peer), a
        witness's co-signature ("cos") or its refusal ("nack": the last head it co-signed,
        unsigned: a forged one only makes the log send another proof)."""
        try:
            t, log, peer, size, root, sig, proofs = TreeHead.parse(raw, self.peers)
        except WireError:
            with self.lock:
                self.counts["sth_rejected"] += 1
            return self.meter.malformed_message("sth")
        if peer == self.index or (t == "req" and log == self.index) or (t != "req" and log != self.index):
            return
        if (t != "nack" and not ed25519.verify(self.peer_pubs[peer], sig, sth_message(log, size, root))) \
                or (t == "req" and peer != log):
            with self.lock:
                self.counts["sth_rejected"] += 1     # a forged or misdirected head
            return
        with self.lock:
            self.counts["sth_received"] += 1
            if t == "req":
                self.witness(log, size, root, proofs)
            elif t == "cos":
                self.add_cosig(peer, size, root, sig)
            elif size == 0 or self.root(size) == root:
                self.witness_last[peer] = size          # its last, to prove from
                self.requested = (-1, 0.0)           # ask again at once
            else:
                self.counts["sth_conflicts"] += 1

    def results(self) -> dict:
        """(under the lock)"""
        return {"log_size": len(self.hashes), "cosigned_tree_size": self.cosigned[0] if self.cosigned else 0,
                "cosigners": len(self.cosigned[2]) if self.cosigned else 0, "sth_interval_s": self.interval_s}
