"""A ledger peer process: hashgraph consensus over real network gossip (Zenoh).

Gossip is push-sync with random peer choice, as in Baird's protocol: every
``gossip_ms`` a peer picks a random other member j and sends it the events j lacks
(judged from the ancestry vector j sent last); j inserts them, then creates a new event
whose other-parent is the sender's latest event, carrying the transactions submitted to
j since (on ``ledger/submit/<j>``: a client submits through any one peer). Each peer
publishes the ordered transactions (each once) on ``ledger/ordered/<i>``, numbered.

Why Zenoh rather than raw sockets: the swarm's processes already share the routers,
liveliness tokens give membership health for free, and a peer on another host only
needs a router endpoint. Lost messages are harmless: the next sync resends what the
peer still lacks, and an event whose parents have not arrived waits in a buffer.
"""

from __future__ import annotations

import hashlib
import json
import random
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import msgpack
import zenoh
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from hfgat.config import config_file_cli
from hfgat.keys import Keys
from hfgat.proc import die_with_parent, install_stop_handlers

from .hashgraph import Event, Hashgraph, HashgraphError, make_event
from .records import public_bytes

MAX_BATCH = 300


def peer_key(run_seed: int, index: int) -> Ed25519PrivateKey:
    """A run's peer identities, derived from its seed (membership fixed per run)."""
    return Ed25519PrivateKey.from_private_bytes(hashlib.sha256(f"hfgat-ledger|{run_seed}|{index}".encode()).digest())


def encode_event(e: Event) -> list:
    return [e.creator, e.seq, e.self_parent, e.other_parent, e.timestamp, list(e.transactions), e.signature]


def decode_event(x) -> Event:
    if not isinstance(x, list) or len(x) != 7:
        raise ValueError("an event is [creator, seq, self_parent, other_parent, timestamp, transactions, signature]")
    c, s, sp, op, ts, txs, sig = x
    if not (isinstance(c, int) and isinstance(s, int) and isinstance(ts, int) and all(isinstance(b, bytes) for b in (sp, op, sig))
            and isinstance(txs, list) and all(isinstance(t, bytes) for t in txs)):
        raise ValueError("event fields have the wrong types")
    return Event(c, s, sp, op, ts, tuple(txs), sig)


@dataclass(frozen=True)
class PeerConfig:
    run: str
    """run id"""
    connect: tuple[str, ...]
    """Zenoh router endpoints"""
    index: int
    """this peer's index in the membership"""
    peers: int
    """number of members"""
    seed: int = 0
    """run seed (identities)"""
    gossip_ms: float = 20.0
    """gossip period, ms"""
    out: str = ""
    """directory for this peer's results ("" : none)"""


class LedgerPeer:
    def __init__(self, cfg: PeerConfig, session, keys: Keys) -> None:
        self.cfg, self.s, self.k = cfg, session, keys
        self.key = peer_key(cfg.seed, cfg.index)
        pubs = [public_bytes(peer_key(cfg.seed, i)) for i in range(cfg.peers)]
        self.hg = Hashgraph(pubs)
        self.lock = threading.Lock()
        # what each member is known to hold (from its last message) and what we have sent
        # it since; a lost message is repaired when the member's next vector arrives
        self.sent = {j: [-1] * cfg.peers for j in range(cfg.peers)}
        self.waiting: list[Event] = []
        self.pending_tx: list[bytes] = []
        self.submitted: dict[bytes, float] = {}
        self.latency_ms: list[float] = []
        self.published = 0
        self.malformed = 0
        self.rng = random.Random(f"{cfg.seed}/{cfg.index}")
        self.pubs = {j: session.declare_publisher(f"{keys.base}/ledger/sync/{j}") for j in range(cfg.peers) if j != cfg.index}
        self.pub_order = session.declare_publisher(f"{keys.base}/ledger/ordered/{cfg.index}",
                                                   congestion_control=zenoh.CongestionControl.BLOCK)
        self.subs = [session.declare_subscriber(f"{keys.base}/ledger/sync/{cfg.index}", self._on_sync),
                     session.declare_subscriber(f"{keys.base}/ledger/submit/{cfg.index}", self._on_submit)]
        self.seen_tx: set[bytes] = set()
        with self.lock:
            self._create(None)

    def _now(self) -> int:
        return time.time_ns()

    def _create(self, other: bytes | None) -> None:
        head = self.hg.heads[self.cfg.index]
        seq = self.hg.nodes[head].ev.seq + 1 if head else 0
        txs = tuple(self.pending_tx[:50])
        self.pending_tx = self.pending_tx[50:]
        e = make_event(self.key, self.cfg.index, seq, head or b"", other or b"", self._now(), txs)
        self.hg.insert(e)

    def _insert_all(self, events: list[Event]) -> None:
        queue = self.waiting + events
        self.waiting = []
        progress = True
        while queue and progress:
            progress = False
            rest = []
            for e in queue:
                if self.hg.has(e.hash):
                    continue
                try:
                    self.hg.insert(e)
                    progress = True
                except HashgraphError as exc:
                    if "unknown parent" in str(exc):
                        rest.append(e)
                    else:
                        self.malformed += 1
            queue = rest
        self.waiting = queue[-2000:]

    def _on_sync(self, sample) -> None:
        try:
            msg = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
            sender, last, head = int(msg["from"]), list(msg["last"]), msg["head"]
            events = [decode_event(x) for x in msg["events"]]
            if not 0 <= sender < self.cfg.peers or len(last) != self.cfg.peers:
                raise ValueError("bad sender or vector")
        except (ValueError, KeyError, TypeError, msgpack.UnpackException):
            with self.lock:
                self.malformed += 1
            return
        with self.lock:
            before = len(self.hg.order)
            self._insert_all(events)
            self.sent[sender] = list(last)
            if isinstance(head, bytes) and self.hg.has(head):
                self._create(head)
            self._publish_order(before)

    def _on_submit(self, sample) -> None:
        tx = sample.payload.to_bytes()
        with self.lock:
            self.pending_tx.append(tx)
            self.submitted.setdefault(tx, time.monotonic())

    def _publish_order(self, before: int) -> None:
        now = time.monotonic()
        for pos in range(before, len(self.hg.order)):
            ev = self.hg.nodes[self.hg.order[pos]].ev
            for tx in ev.transactions:
                digest = hashlib.sha256(tx).digest()
                if digest in self.seen_tx:
                    continue  # the same decision submitted twice takes effect once
                self.seen_tx.add(digest)
                t0 = self.submitted.pop(tx, None)
                if t0 is not None:
                    self.latency_ms.append((now - t0) * 1000.0)
                self.pub_order.put(msgpack.packb({"peer": self.cfg.index, "index": self.published, "tx": tx}))
                self.published += 1

    def gossip_once(self) -> None:
        j = self.rng.choice([p for p in range(self.cfg.peers) if p != self.cfg.index])
        with self.lock:
            have = self.sent[j]
            out = []
            for c in range(self.cfg.peers):
                chain = self.hg.by_creator[c]
                for s in range(have[c] + 1, (max(chain) + 1) if chain else 0):
                    h = chain.get(s)
                    if h is not None:
                        out.append(self.hg.nodes[h].ev)
            out.sort(key=lambda e: sum(self.hg.nodes[e.hash].last))  # parents before children
            out = out[:MAX_BATCH]
            for e in out:
                have[e.creator] = max(have[e.creator], e.seq)
            head = self.hg.heads[self.cfg.index]
            last = self.hg.nodes[head].last if head else [-1] * self.cfg.peers
            payload = msgpack.packb({"from": self.cfg.index, "last": list(last), "head": head,
                                     "events": [encode_event(e) for e in out]})
        self.pubs[j].put(payload)

    def results(self) -> dict:
        with self.lock:
            return {"peer": self.cfg.index, "events": len(self.hg.nodes), "rounds": self.hg.max_round,
                    "ordered_events": len(self.hg.order), "ordered_transactions": self.published,
                    "order": [h.hex() for h in self.hg.order], "consensus_latency_ms": self.latency_ms,
                    "forkers": sorted(self.hg.forkers), "malformed": self.malformed}

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        for p in self.pubs.values():
            p.undeclare()
        self.pub_order.undeclare()


def main(cfg: PeerConfig) -> int:
    from hfgat.zconf import client_config

    die_with_parent()
    stop = install_stop_handlers()
    keys = Keys(cfg.run)
    with zenoh.open(client_config(list(cfg.connect))) as session:
        peer = LedgerPeer(cfg, session, keys)
        token = session.liveliness().declare_token(keys.alive("ledger", cfg.index))
        try:
            while not stop.wait(cfg.gossip_ms / 1000.0):
                peer.gossip_once()
        finally:
            if cfg.out:
                Path(cfg.out).mkdir(parents=True, exist_ok=True)
                (Path(cfg.out) / f"ledger-{cfg.index}.json").write_text(json.dumps(peer.results()))
            token.undeclare()
            peer.close()
    return 0


def _validate(cfg: PeerConfig) -> None:
    from hfgat.errors import ConfigError

    if not 0 <= cfg.index < cfg.peers or cfg.peers < 4:
        raise ConfigError(f"need 4 or more peers and 0 <= index < peers (got index {cfg.index} of {cfg.peers})")


def cli(argv: list[str] | None = None) -> int:
    cfg = config_file_cli("ledger", "HF-GAT ledger peer", PeerConfig, argv, _validate)
    return cfg if isinstance(cfg, int) else main(cfg)


if __name__ == "__main__":
    sys.exit(cli())
