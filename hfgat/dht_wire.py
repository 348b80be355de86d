"""The DHT's RPC messages: a signed request around a call, and the reply.

A request is ``{body, pub, sig}``: ``body`` is the msgpack of a :class:`Call`, ``pub``
the caller's Ed25519 key (its node id is SHA-256 of it) and ``sig`` its signature of
``REQ_TAG + body``. A reply is a map with ``ok`` and, as its op has them, ``nodes``,
``record``, ``results`` and ``error``. Every parser checks types, sizes and ranges and
raises ``hfgat.errors.WireError``; a record's signature is checked by whoever stores or
reads it (``hfgat.records``).
"""

from __future__ import annotations

from dataclasses import dataclass

import msgpack
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from . import ed25519
from .errors import WireError
from .fields import byte_string, field, int_in, list_of, text, unpack_map
from .identity import public_bytes
from .records import MAX_SALT, MAX_SEQ, MAX_VALUE, Record, RecordError

REQ_TAG = b"hfgat-dht-rpc/1|"
"""domain of a request's signature"""
OPS = ("ping", "find_node", "find_value", "store", "store_many")
MAX_STORE_BATCH = 32
"""records in one store_many"""
MAX_REQUEST_BYTES = 4 << 20
MAX_REPLY_BYTES = 1 << 20
MAX_REPLY_NODES = 80
"""node ids in one reply (four times k = 20)"""


def record_to_wire(r: Record) -> list:
    return [r.pub, r.salt, r.seq, r.value, r.sig]


def _record(x) -> Record:
    """A wire record [public key, salt, seq, value, signature]; WireError unless each
    field has its type and size (its signature is checked on put and on get)."""
    pub, salt, seq, value, sig = list_of(x, "record", 5, 5)
    return Record(byte_string(pub, "record.pub", sizes=(32,)), byte_string(salt, "record.salt", MAX_SALT),
                  int_in(seq, "record.seq", 0, MAX_SEQ), byte_string(value, "record.value", MAX_VALUE),
                  byte_string(sig, "record.sig", sizes=(64,)))


def record_from_wire(x) -> Record:
    """A record a replica returned; RecordError if it is not one."""
    try:
        return _record(x)
    except WireError as exc:
        raise RecordError(f"a record is [public key, salt, seq, value, signature] ({exc})") from None


def _cas(x) -> int | None:
    return None if x is None else int_in(x, "dht cas", 0, MAX_SEQ)


@dataclass(frozen=True)
class Call:
    """One RPC: ``target`` (32 bytes) for the lookups and store, ``record`` and ``cas``
    for store, ``items`` ((target, record, cas) each) for store_many."""
    op: str
    target: bytes | None = None
    record: Record | None = None
    cas: int | None = None
    items: tuple[tuple[bytes, Record, int | None], ...] = ()

    def to_bytes(self) -> bytes:
        m: dict = {"op": self.op}
        if self.target is not None:
            m["target"] = self.target
        if self.op == "store":
            m["record"], m["cas"] = record_to_wire(self.record), self.cas
        if self.op == "store_many":
            m["items"] = [[t, record_to_wire(r), c] for t, r, c in self.items]
        return msgpack.packb(m)

    @classmethod
    def parse(cls, body: bytes) -> Call:
        m = unpack_map(body, "dht body", MAX_REQUEST_BYTES)
        op = field(m, "op", "dht body")
        if op not in OPS:
            raise WireError(f"dht body.op: expected one of {', '.join(OPS)} (got {op!r:.40})")
        target = record = cas = None
        items: list = []
        if op in ("find_node", "find_value", "store"):
            target = byte_string(field(m, "target", "dht body"), "dht body.target", sizes=(32,))
        if op == "store":
            record, cas = _record(field(m, "record", "dht body")), _cas(m.get("cas"))
        if op == "store_many":
            for i in list_of(field(m, "items", "dht body"), "dht body.items", MAX_STORE_BATCH, 1):
                tgt, rec, c = list_of(i, "dht body.items item", 3, 3)
                items.append((byte_string(tgt, "dht item target", sizes=(32,)), _record(rec), _cas(c)))
        return cls(op, target, record, cas, tuple(items))


@dataclass(frozen=True)
class Request:
    """A call signed by its caller; ``authentic()`` before the body is trusted."""
    body: bytes
    pub: bytes
    sig: bytes

    @classmethod
    def signed(cls, key: Ed25519PrivateKey, call: Call) -> Request:
        body = call.to_bytes()
        return cls(body, public_bytes(key), key.sign(REQ_TAG + body))

    def to_bytes(self) -> bytes:
        return msgpack.packb({"body": self.body, "pub": self.pub, "sig": self.sig})

    @classmethod
    def parse(cls, raw: bytes) -> Request:
        m = unpack_map(raw, "dht request", MAX_REQUEST_BYTES)
        return cls(byte_string(field(m, "body", "dht request"), "dht request.body", MAX_REQUEST_BYTES),
                   byte_string(field(m, "pub", "dht request"), "dht request.pub", sizes=(32,)),
                   byte_string(field(m, "sig", "dht request"), "dht request.sig", sizes=(64,)))

    def authentic(self) -> bool:
        return ed25519.verify(self.pub, self.sig, REQ_TAG + self.body)


@dataclass(frozen=True)
class Reply:
    """A node's answer. ``record`` stays in its wire form: the reader checks it
    (``record_from_wire``, then its signature) and counts a bad one as rejected."""
    ok: bool
    nodes: tuple[bytes, ...] = ()
    record: list | None = None
    results: tuple[Reply, ...] = ()
    error: str | None = None

    def to_map(self) -> dict:
        m: dict = {"ok": self.ok}
        if self.nodes:
            m["nodes"] = list(self.nodes)
        if self.record is not None:
            m["record"] = self.record
        if self.results:
            m["results"] = [r.to_map() for r in self.results]
        if self.error is not None:
            m["error"] = self.error
        return m

    def to_bytes(self) -> bytes:
        return msgpack.packb(self.to_map())

    @classmethod
    def _of(cls, m: dict, what: str, nested: bool) -> Reply:
        ok = field(m, "ok", what)
        if not isinstance(ok, bool):
            raise WireError(f"{what}.ok: expected a boolean")
        nodes = tuple(byte_string(b, f"{what}.nodes", sizes=(32,))
                      for b in list_of(m.get("nodes", []), f"{what}.nodes", MAX_REPLY_NODES))
        results = ()
        if not nested:
            items = list_of(m.get("results", []), f"{what}.results", MAX_STORE_BATCH)
            if not all(isinstance(r, dict) for r in items):
                raise WireError(f"{what}.results: expected maps")
            results = tuple(cls._of(r, f"{what}.results item", True) for r in items)
        error = m.get("error")
        if error is not None:
            text(error, f"{what}.error", 1000)
        return cls(ok, nodes, m.get("record"), results, error)

    @classmethod
    def parse(cls, raw: bytes) -> Reply:
        return cls._of(unpack_map(raw, "dht reply", MAX_REPLY_BYTES), "dht reply", False)
