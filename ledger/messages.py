"""The wire schemas of a ledger peer's keys: what it reads and writes on ``ledger/events``,
``ledger/sync/<i>``, ``ledger/sth/<i>``, ``ledger/store/<i>`` and ``ledger/submit/<i>``.

Every message a peer receives, on every key, is checked here against its schema and the
run's membership (``peers``) before any of it is used: types, integers in their ranges
(member indices below ``peers``; sequence numbers, sizes and indices below MAX_INDEX),
byte strings and lists of bounded lengths, messages of bounded size. A message that
fails raises WireError; the peer drops it and counts it (``malformed``, by key in
``malformed_by_key``). What the checks cannot judge (signatures, parents, whether a head
extends the last one) is left to the hashgraph and the audit log, which refuse and count
it too. The encoders write the same maps, field for field, that the parsers read.
"""

from __future__ import annotations

import msgpack

from hfgat.decisions import MAX_TX_BYTES
from hfgat.errors import WireError

from .hashgraph import Event
from .records import MAX_INDEX, byte_string, field, int_in, list_of, text, unpack_map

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
DHT value, ledger.records.MAX_VALUE)"""
MAX_EVENT_TEXT = 1024
MAX_TIMESTAMP = 2 ** 63
"""an event's timestamp (ns since the epoch) is signed as 8 signed bytes"""
MAX_PROOF_HASHES = 128
"""hashes in one consistency proof (about 2 log2 of the tree size)"""
HASH_OR_NONE = (0, 32)

__all__ = ["MAX_INDEX", "encode_event", "decode_event", "parse_sync", "parse_relay", "parse_sth", "parse_submission",
           "check_decision", "sync_message", "relay_message", "sth_request", "sth_cosign", "sth_nack"]


# ------------------------------------------------------------ events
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
def parse_sync(raw: bytes, peers: int) -> tuple[int, list[int], bytes | None, list, list[bytes]]:
    """A push-sync on ``ledger/sync/<i>``: (sender, its vector, its head, the wire events,
    the hashes it asks for)."""
    m = unpack_map(raw, "sync", MAX_SYNC_BYTES)
    sender = int_in(field(m, "from", "sync"), "sync.from", 0, peers)
    head = field(m, "head", "sync")
    if head is not None:
        byte_string(head, "sync.head", sizes=(32,))
    events = list_of(field(m, "events", "sync"), "sync.events", MAX_WIRE_EVENTS)
    want = list_of(m.get("want", []), "sync.want", MAX_WANT)
    for h in want:
        byte_string(h, "sync.want", sizes=(32,))
    return sender, _vector(m, "sync", peers), head, events, want


def sync_message(sender: int, last: list[int], head: bytes | None, events: list[Event], want: list[bytes]) -> bytes:
    """A push-sync (``parse_sync``)."""
    return msgpack.packb({"from": sender, "last": list(last), "head": head,
                          "events": [encode_event(e) for e in events], "want": want})


def parse_relay(raw: bytes, peers: int) -> tuple[int, list[int], int, list, int, list[bytes], int | None]:
    """A relay message on ``ledger/events``: (sender, its vector, the member it names or
    -1, the wire events (the named one last), the want budget, pooled decisions, the
    member it says went silent or None)."""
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
    return sender, _vector(m, "relay", peers), named, events, want, pooled, silent


def relay_message(sender: int, last: list[int], named: int, events: list[Event], want: int | None = None,
                  txs: list[bytes] | None = None, silent: int | None = None) -> bytes:
    """A relay message (``parse_relay``); the optional fields only when given."""
    msg = {"from": sender, "last": last, "next": named, "events": [encode_event(e) for e in events]}
    if want is not None:
        msg["want"] = want
    if txs is not None:
        msg["txs"] = txs
    if silent is not None:
        msg["silent"] = silent
    return msgpack.packb(msg)


# ------------------------------------------------------------ tree heads
def parse_sth(raw: bytes, peers: int) -> tuple[str, int, int, int, bytes, bytes, list | None]:
    """Tree-head traffic on ``ledger/sth/<i>``: (kind, log, peer, size, root, signature,
    the request's proofs: [witness, size it proves from, hashes] each)."""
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
    return t, log, peer, size, root, sig, proofs


def _sth(t: str, log: int, peer: int, size: int, root: bytes, sig: bytes, **extra) -> bytes:
    return msgpack.packb({"t": t, "log": log, "peer": peer, "size": size, "root": root, "sig": sig, **extra})


def sth_request(log: int, size: int, root: bytes, sig: bytes, proofs: list) -> bytes:
    """A log's request to co-sign its head, signed by the log's peer (``parse_sth``)."""
    return _sth("req", log, log, size, root, sig, proofs=proofs)


def sth_cosign(log: int, peer: int, size: int, root: bytes, sig: bytes) -> bytes:
    """A witness's co-signature of a log's head."""
    return _sth("cos", log, peer, size, root, sig)


def sth_nack(log: int, peer: int, size: int, root: bytes) -> bytes:
    """A witness's refusal, naming the last head of the log it co-signed (unsigned)."""
    return _sth("nack", log, peer, size, root, b"")


# ------------------------------------------------------------ submissions
def parse_submission(raw: bytes) -> tuple[int, bytes, str, bytes, bytes]:
    """A critical event on ``ledger/store/<i>``: (uav, its public key, the event, the
    compliance proofs, the UAV's signature)."""
    m = unpack_map(raw, "critical event", MAX_STORE_BYTES)
    return (int_in(field(m, "uav", "critical event"), "critical event.uav", 0, 2 ** 32),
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
