"""The ledger peers' messages: signed hashgraph events and what carries them (push-sync
on ``ledger/sync/<i>``, relay on ``ledger/events``), tree-head traffic on
``ledger/sth/<i>``, a UAV's critical event on ``ledger/store/<i>`` and a decision to
order on ``ledger/submit/<i>``.

Each message is a typed tuple with ``to_bytes`` and a ``parse`` that checks it against its
schema and the run's membership (``peers``) before any of it is used: types, integers in
their ranges (member indices below ``peers``; sequence numbers, sizes and indices below
MAX_INDEX), byte strings and lists of bounded lengths, messages of bounded size. A
message that fails raises WireError; the peer drops it and counts it (``malformed``, by
key in ``malformed_by_key``). What the schema cannot judge (signatures, parents, whether
a head extends the last one) is left to the hashgraph and the audit log, which refuse and
count it too. Events inside a sync or relay stay in their wire form until the receiver
has checked it does not hold them already (``decode_event``).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import NamedTuple

import msgpack
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from .decisions import MAX_TX_BYTES
from .errors import WireError
from .fields import MAX_INDEX, byte_string, field, int_in, list_of, text, unpack_map
from .identity import public_bytes

MAX_BATCH = 300
"""push: events in one push-sync batch"""
MAX_WANT = 64
"""hashes one sync asks for, and fork evidence sent at once"""
POOL_TX_BYTES = 512
"""relay: a decision of at most this many bytes submitted while a chain runs also goes
to every member at once, and whichever member the chain names next puts it into its
event; bigger ones (the blockchain-logging baseline's whole records) wait for their own
peer's turn"""
MAX_EVENT_TXS = 50
"""transactions in one event"""
MAX_WIRE_EVENTS = MAX_BATCH + MAX_WANT * 32
"""events in one push-sync (a batch and fork evidence, or what was asked for: MAX_WANT
events with 32 self-ancestors each)"""
MAX_SYNC_BYTES = 16 << 20
MAX_STH_BYTES = 64 * 1024
MAX_STORE_BYTES = 256 * 1024
MAX_PROOF_BYTES = 32 * 1024
"""a critical event's compliance proofs (two rules: ~2 kB; its audit record must fit a
DHT value, hfgat.records.MAX_VALUE)"""
MAX_EVENT_TEXT = 1024
MAX_TIMESTAMP = 2 ** 63
"""an event's timestamp (ns since the epoch) is signed as 8 signed bytes"""
MAX_PROOF_HASHES = 128
"""hashes in one consistency proof (about 2 log2 of the tree size)"""
HASH_OR_NONE = (0, 32)


# ------------------------------------------------------------ events
class _once:
    """A computed attribute kept on first use, like functools.cached_property but
    without the lock that Python 3.11's takes on every first access (two per event on
    the ledger's hot path)."""

    def __init__(self, f) -> None:
        self.f, self.name = f, f.__name__

    def __get__(self, obj, cls=None):
        if obj is None:
            return self
        v = obj.__dict__[self.name] = self.f(obj)
        return v


@dataclass(frozen=True)
class Event:
    creator: int
    seq: int
    self_parent: bytes
    other_parent: bytes
    timestamp: int
    """creator's clock, ns"""
    transactions: tuple[bytes, ...]
    signature: bytes = b""

    @_once
    def _content(self) -> bytes:
        parts = (self.creator.to_bytes(2, "big"), self.seq.to_bytes(8, "big"), self.self_parent,
                 self.other_parent, self.timestamp.to_bytes(8, "big", signed=True),
                 len(self.transactions).to_bytes(4, "big"), *self.transactions)
        return hashlib.sha256(b"".join(len(p).to_bytes(4, "big") + p for p in parts)).digest()

    def content(self) -> bytes:
        """What the creator signs (computed once per event: frozen, so it cannot change)."""
        return self._content

    @_once
    def hash(self) -> bytes:
        return hashlib.sha256(self._content + self.signature).digest()


def make_event(key: Ed25519PrivateKey, creator: int, seq: int, self_parent: bytes, other_parent: bytes,
               timestamp: int, transactions: tuple[bytes, ...] = ()) -> Event:
    e = Event(creator, seq, self_parent, other_parent, timestamp, transactions)
    return Event(creator, seq, self_parent, other_parent, timestamp, transactions, key.sign(e.content()))


def encode_event(e: Event) -> list:
    return [e.creator, e.seq, e.self_parent, e.other_parent, e.timestamp, list(e.transactions), e.signature]


def decode_event(x, peers: int) -> Event:
    """A wire event [creator, seq, self_parent, other_parent, timestamp, transactions,
    signature]; WireError unless every field has its type and range."""
    c, s, sp, op, ts, txs, sig = list_of(x, "event", 7, 7)
    txs = list_of(txs, "event transactions", MAX_EVENT_TXS)
    for t in txs:
        byte_string(t, "event transaction", MAX_TX_BYTES)
    return Event(int_in(c, "event creator", 0, peers), int_in(s, "event seq", 0, MAX_INDEX),
                 byte_string(sp, "event self-parent", sizes=HASH_OR_NONE),
                 byte_string(op, "event other-parent", sizes=HASH_OR_NONE),
                 int_in(ts, "event timestamp", 0, MAX_TIMESTAMP), tuple(txs), byte_string(sig, "event signature", sizes=(64,)))


def _vector(m: dict, what: str, peers: int) -> list[int]:
    """A member's ancestry vector: per member, the last position it holds (-1: none)."""
    v = list_of(field(m, "last", what), f"{what}.last", peers, peers)
    for x in v:
        int_in(x, f"{what}.last", -1, MAX_INDEX)
    return list(v)


# ------------------------------------------------------------ gossip
class SyncMessage(NamedTuple):
    """A push-sync on ``ledger/sync/<i>``: the sender's vector and head, events in wire
    form (``encode_event``) and the hashes it asks for."""
    sender: int
    last: list[int]
    head: bytes | None
    events: list
    want: list[bytes]

    def to_bytes(self) -> bytes:
        return msgpack.packb({"from": self.sender, "last": list(self.last), "head": self.head,
                              "events": list(self.events), "want": list(self.want)})

    @classmethod
    def parse(cls, raw: bytes, peers: int) -> SyncMessage:
        m = unpack_map(raw, "sync", MAX_SYNC_BYTES)
        sender = int_in(field(m, "from", "sync"), "sync.from", 0, peers)
        head = field(m, "head", "sync")
        if head is not None:
            byte_string(head, "sync.head", sizes=(32,))
        events = list_of(field(m, "events", "sync"), "sync.events", MAX_WIRE_EVENTS)
        want = list_of(m.get("want", []), "sync.want", MAX_WANT)
        for h in want:
            byte_string(h, "sync.want", sizes=(32,))
        return cls(sender, _vector(m, "sync", peers), head, events, want)


class RelayMessage(NamedTuple):
    """A relay message on ``ledger/events``: the sender's vector, the member it names
    (-1: none), events in wire form (the named one last), the want budget, pooled
    decisions, and the member it says went silent. The optional fields go on the wire
    only when given."""
    sender: int
    last: list[int]
    named: int
    events: list
    want: int | None = None
    txs: list[bytes] | None = None
    silent: int | None = None

    def to_bytes(self) -> bytes:
        msg = {"from": self.sender, "last": list(self.last), "next": self.named, "events": list(self.events)}
        for k, v in (("want", self.want), ("txs", self.txs), ("silent", self.silent)):
            if v is not None:
                msg[k] = v
        return msgpack.packb(msg)

    @classmethod
    def parse(cls, raw: bytes, peers: int) -> RelayMessage:
        """A relay as received: ``want`` 0 and ``txs`` empty when absent."""
        m = unpack_map(raw, "relay", MAX_SYNC_BYTES)
        sender = int_in(field(m, "from", "relay"), "relay.from", 0, peers)
        named = int_in(field(m, "next", "relay"), "relay.next", -1, peers)
        events = list_of(field(m, "events", "relay"), "relay.events", MAX_WANT)
        want = int_in(m.get("want", 0), "relay.want", 0, peers + 1)
        pooled = list_of(m.get("txs", []), "relay.txs", MAX_EVENT_TXS)
        for t in pooled:
            byte_string(t, "relay.txs", POOL_TX_BYTES)
        silent = m.get("silent")
        if silent is not None:
            int_in(silent, "relay.silent", 0, peers)
        return cls(sender, _vector(m, "relay", peers), named, events, want, pooled, silent)


# ------------------------------------------------------------ tree heads
def sth_message(log: int, size: int, root: bytes) -> bytes:
    """What a log's operator and its witnesses sign: the tree head of log ``log`` (the
    index of the peer that runs it), so that a signature cannot be replayed for another
    peer's log."""
    return b"hfgat-sth/2|" + log.to_bytes(2, "big") + size.to_bytes(8, "big") + root


class TreeHead(NamedTuple):
    """Tree-head traffic on ``ledger/sth/<i>``: a log's request to co-sign its head
    (``kind`` "req", signed by the log's peer, with per witness [witness, size it proves
    from, consistency hashes] in ``proofs``), a witness's co-signature ("cos") or its
    refusal ("nack", unsigned, naming the last head of the log it co-signed)."""
    kind: str
    log: int
    peer: int
    size: int
    root: bytes
    sig: bytes
    proofs: list | None = None

    @classmethod
    def request(cls, log: int, size: int, root: bytes, sig: bytes, proofs: list) -> TreeHead:
        return cls("req", log, log, size, root, sig, proofs)

    @classmethod
    def cosign(cls, log: int, peer: int, size: int, root: bytes, sig: bytes) -> TreeHead:
        return cls("cos", log, peer, size, root, sig)

    @classmethod
    def nack(cls, log: int, peer: int, size: int, root: bytes) -> TreeHead:
        return cls("nack", log, peer, size, root, b"")

    def to_bytes(self) -> bytes:
        m = {"t": self.kind, "log": self.log, "peer": self.peer, "size": self.size, "root": self.root, "sig": self.sig}
        if self.kind == "req":
            m["proofs"] = self.proofs
        return msgpack.packb(m)

    @classmethod
    def parse(cls, raw: bytes, peers: int) -> TreeHead:
        m = unpack_map(raw, "sth", MAX_STH_BYTES)
        t = field(m, "t", "sth")
        if t not in ("req", "cos", "nack"):
            raise WireError(f"sth.t: expected req, cos or nack (got {t!r:.40})")
        log = int_in(field(m, "log", "sth"), "sth.log", 0, peers)
        peer = int_in(field(m, "peer", "sth"), "sth.peer", 0, peers)
        size = int_in(field(m, "size", "sth"), "sth.size", 0, MAX_INDEX)
        root = byte_string(field(m, "root", "sth"), "sth.root", sizes=HASH_OR_NONE)
        sig = byte_string(field(m, "sig", "sth"), "sth.sig", sizes=(0,) if t == "nack" else (64,))
        proofs = None
        if t == "req":
            proofs = list_of(field(m, "proofs", "sth"), "sth.proofs", peers)
            for p in proofs:
                w, frm, hashes = list_of(p, "sth.proofs item", 3, 3)
                int_in(w, "sth.proofs witness", 0, peers)
                int_in(frm, "sth.proofs size", 0, MAX_INDEX)
                for h in list_of(hashes, "sth.proofs hashes", MAX_PROOF_HASHES):
                    byte_string(h, "sth.proofs hash", sizes=(32,))
        return cls(t, log, peer, size, root, sig, proofs)


# ------------------------------------------------------------ submissions
def entry_signed_part(uav: int, event: str, proof: bytes) -> bytes:
    """What a UAV signs for one critical event (and what its audit record proves)."""
    return b"hfgat-audit/1|" + uav.to_bytes(4, "big") + event.encode() + b"|" + proof


class CriticalEvent(NamedTuple):
    """A UAV's critical event on ``ledger/store/<i>``: the UAV, its public key, the
    event's text, its compliance proofs and the UAV's signature of them."""
    uav: int
    pub: bytes
    event: str
    proof: bytes
    sig: bytes

    @classmethod
    def signed(cls, key: Ed25519PrivateKey, uav: int, event: str, proof: bytes) -> CriticalEvent:
        return cls(uav, public_bytes(key), event, proof, key.sign(entry_signed_part(uav, event, proof)))

    def to_bytes(self) -> bytes:
        return msgpack.packb({"uav": self.uav, "pub": self.pub, "event": self.event, "proof": self.proof, "sig": self.sig})

    @classmethod
    def parse(cls, raw: bytes) -> CriticalEvent:
        m = unpack_map(raw, "critical event", MAX_STORE_BYTES)
        return cls(int_in(field(m, "uav", "critical event"), "critical event.uav", 0, 2 ** 32),
                   byte_string(field(m, "pub", "critical event"), "critical event.pub", sizes=(32,)),
                   text(field(m, "event", "critical event"), "critical event.event", MAX_EVENT_TEXT),
                   byte_string(field(m, "proof", "critical event"), "critical event.proof", MAX_PROOF_BYTES),
                   byte_string(field(m, "sig", "critical event"), "critical event.sig", sizes=(64,)))


def check_decision(raw: bytes) -> bytes:
    """A decision to order on ``ledger/submit/<i>``: 1 to MAX_TX_BYTES bytes (the bound
    of the processes that read the order, ``hfgat.decisions``)."""
    if not 0 < len(raw) <= MAX_TX_BYTES:
        raise WireError(f"decision: expected 1 to {MAX_TX_BYTES} bytes (got {len(raw)})")
    return raw
