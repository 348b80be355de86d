"""Audit records of critical events and their offline verification.

A record carries the UAV's compliance proof (``compliance.zk``) for one critical event, the
UAV's Ed25519 signature over it, and its place in an RFC 9162 audit log: which log (each
ledger peer runs one, of the events it took in), leaf index, inclusion path, and the
signed tree head (log, size, root) co-signed by ledger peers acting as witnesses.
``verify`` checks everything offline given the peers' public keys: the signature, the
proof, the inclusion of the record's leaf in the tree head, and that at least 2/3 of the
peers signed that tree head. A record read back (``from_bytes``, ``from_json``) is
checked against its schema first (types, 32-byte keys and hashes, 64-byte signatures,
bounded sizes, a UAV id that fits 4 bytes and a log index 2, sizes and indices below
2**53), so that ``verify`` only ever judges a well-formed record; anything else is
ValueError("not an audit record: ...").
"""

from __future__ import annotations

import base64
import hashlib
import json
from dataclasses import dataclass

import msgpack

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from hfgat.errors import WireError

from hfgat import ed25519

from . import merkle
from hfgat.fields import MAX_INDEX, byte_string, int_in, list_of, text
from hfgat.identity import public_bytes
from hfgat.ledger_wire import entry_signed_part, sth_message
from hfgat.records import MAX_VALUE
from compliance.zk import verify_bundle

MAX_EVENT_TEXT = 1024
MAX_PATH = 64
"""hashes in an inclusion path (log2 of the tree size, below 2**53)"""
MAX_COSIGNERS = 1024


def _b64(b: bytes) -> str:
    return base64.b64encode(b).decode()


def _unb64(s: str) -> bytes:
    if not isinstance(s, str) or len(s) > 2 * MAX_VALUE:
        raise ValueError("expected a base64 string")
    return base64.b64decode(s.encode(), validate=True)


def audit_salt(proof: bytes) -> bytes:
    """The DHT salt of an event's audit record: the record lives under
    H(peer key || "audit|" H(proof)), i.e. it is found from hash(proof) (Algorithm 2)."""
    return b"audit|" + hashlib.sha256(proof).digest()


@dataclass(frozen=True)
class AuditRecord:
    uav: int
    uav_pub: bytes
    event: str
    """what happened and when (the proof's context), e.g. 'reflexive|t=12.3'"""
    proof: bytes
    signature: bytes
    log: int
    """the ledger peer whose log holds the record"""
    leaf_index: int
    tree_size: int
    path: tuple[bytes, ...]
    root: bytes
    cosignatures: tuple[tuple[int, bytes], ...]
    """(peer index, Ed25519 signature of the tree head)"""

    def signed_part(self) -> bytes:
        return entry_signed_part(self.uav, self.event, self.proof)

    @property
    def leaf(self) -> bytes:
        return self.signed_part() + self.signature

    @property
    def key(self) -> bytes:
        """The DHT key of the record: hash(proof), as in Algorithm 2."""
        return hashlib.sha256(self.proof).digest()

    def to_json(self) -> str:
        return json.dumps({"uav": self.uav, "uav_pub": _b64(self.uav_pub), "event": self.event,
                           "proof": _b64(self.proof), "signature": _b64(self.signature),
                           "log": self.log, "leaf_index": self.leaf_index, "tree_size": self.tree_size,
                           "path": [_b64(p) for p in self.path], "root": _b64(self.root),
                           "cosignatures": [[i, _b64(s)] for i, s in self.cosignatures]}, indent=1)

    def to_bytes(self) -> bytes:
        """The compact form the DHT stores (msgpack: the proof as raw bytes, a third
        smaller than the JSON's base64; the record is copied to every replica)."""
        return msgpack.packb([self.uav, self.uav_pub, self.event, self.proof, self.signature, self.log,
                              self.leaf_index, self.tree_size, list(self.path), self.root,
                              [list(c) for c in self.cosignatures]])

    @classmethod
    def checked(cls, u, pub, ev, proof, sig, log, i, n, path, root, cos) -> "AuditRecord":
        """A record from its fields, each checked against the schema (WireError naming the
        first that fails)."""
        path = list_of(path, "audit record path", MAX_PATH)
        cos = list_of(cos, "audit record cosignatures", MAX_COSIGNERS)
        return cls(int_in(u, "audit record uav", 0, 2 ** 32), byte_string(pub, "audit record uav_pub", sizes=(32,)),
                   text(ev, "audit record event", MAX_EVENT_TEXT), byte_string(proof, "audit record proof", MAX_VALUE),
                   byte_string(sig, "audit record signature", sizes=(64,)), int_in(log, "audit record log", 0, 2 ** 16),
                   int_in(i, "audit record leaf_index", 0, MAX_INDEX), int_in(n, "audit record tree_size", 0, MAX_INDEX),
                   tuple(byte_string(p, "audit record path", sizes=(32,)) for p in path),
                   byte_string(root, "audit record root", sizes=(32,)),
                   tuple((int_in(j, "audit record cosigner", 0, 2 ** 16), byte_string(c, "audit record cosignature",
                                                                                       sizes=(64,)))
                         for j, c in (list_of(x, "audit record cosignature", 2, 2) for x in cos)))

    @classmethod
    def from_bytes(cls, raw: bytes) -> "AuditRecord":
        try:
            if len(raw) > MAX_VALUE:
                raise ValueError(f"more than {MAX_VALUE} bytes")
            fields = msgpack.unpackb(raw, raw=False)
            return cls.checked(*list_of(fields, "audit record", 11, 11))
        except Exception as exc:    # msgpack's own kinds, WireError, ValueError
            raise ValueError(f"not an audit record: {exc}") from None

    @classmethod
    def from_json(cls, text: str) -> "AuditRecord":
        try:
            d = json.loads(text)
            if not isinstance(d, dict):
                raise ValueError("expected a JSON object")
            cos = list_of(d["cosignatures"], "audit record cosignatures", MAX_COSIGNERS)
            return cls.checked(d["uav"], _unb64(d["uav_pub"]), d["event"], _unb64(d["proof"]), _unb64(d["signature"]),
                               d["log"], d["leaf_index"], d["tree_size"],
                               [_unb64(p) for p in list_of(d["path"], "audit record path", MAX_PATH)],
                               _unb64(d["root"]),
                               [[i, _unb64(s)] for i, s in (list_of(x, "audit record cosignature", 2, 2) for x in cos)])
        except (KeyError, TypeError, ValueError, WireError, RecursionError) as exc:
            raise ValueError(f"not an audit record: {exc}") from None


def verify(rec: AuditRecord, peer_keys: list[bytes], uav_keys: list[bytes] | None = None) -> list[str]:
    """Problems found (empty: the record verifies). ``uav_keys``: the UAVs' registered
    public keys, by UAV id (None: the record's own key is taken as the UAV's)."""
    problems = []
    if uav_keys is not None and not (0 <= rec.uav < len(uav_keys) and uav_keys[rec.uav] == rec.uav_pub):
        problems.append(f"the record's key is not UAV {rec.uav}'s registered key")
    if not ed25519.verify(rec.uav_pub, rec.signature, rec.signed_part()):
        problems.append("the UAV's signature does not verify")
    try:
        verify_bundle(rec.proof, rec.event.encode())
    except ValueError as exc:
        problems.append(f"the compliance proof does not verify ({exc})")
    except (IndexError, UnicodeDecodeError):
        problems.append("the compliance proof does not parse")
    if not merkle.verify_inclusion(merkle.leaf_hash(rec.leaf), rec.leaf_index, rec.tree_size, list(rec.path), rec.root):
        problems.append("the record is not included in the tree head")
    good = set()
    msg = sth_message(rec.log, rec.tree_size, rec.root)
    for i, sig in rec.cosignatures:
        if 0 <= i < len(peer_keys) and ed25519.verify(peer_keys[i], sig, msg):
            good.add(i)
    if 3 * len(good) < 2 * len(peer_keys):
        problems.append(f"the tree head is co-signed by {len(good)} of {len(peer_keys)} peers (needs 2/3)")
    return problems


def build_log(entries: list[tuple[int, Ed25519PrivateKey, str, bytes]], peer_keys: list[Ed25519PrivateKey],
              signers: int | None = None, log: int = 0) -> list[AuditRecord]:
    """Append (uav, uav key, event, proof bytes) entries to a fresh log run by peer
    ``log``, co-sign its head by ``signers`` peers (default all), and return every entry's
    record. (What the ledger peers do together; used by tests and demos.)"""
    parts = []
    for uav, key, event, proof in entries:
        parts.append((uav, key, event, proof, key.sign(entry_signed_part(uav, event, proof))))
    leaves = [entry_signed_part(u, e, p) + s for u, _, e, p, s in parts]
    hashes = [merkle.leaf_hash(x) for x in leaves]
    root = merkle.root_from_hashes(hashes)
    msg = sth_message(log, len(leaves), root)
    n = len(peer_keys) if signers is None else signers
    cos = tuple((i, peer_keys[i].sign(msg)) for i in range(n))
    return [AuditRecord(u, public_bytes(k), e, p, s, log, i, len(leaves), tuple(merkle.inclusion_path(i, hashes)), root, cos)
            for i, (u, k, e, p, s) in enumerate(parts)]
