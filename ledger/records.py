"""Signed mutable records of the DHT, in the manner of BitTorrent's BEP 44: a record is
stored under target = SHA-256(public key || salt), carries a sequence
number and an Ed25519 signature over (salt, seq, value), and is validated on put and on
get. A put must carry a higher sequence number than the stored record (a stale one is
rejected) and, with compare-and-swap, name the sequence number it replaces.

Also the bounded field checks that every receive path of the ledger's processes uses
(``unpack_map``, ``int_in``, ``byte_string``, ``text``, ``list_of``: the ledger peer's
messages in ``ledger.peer``, the DHT's RPCs and records in ``ledger.dht``, the ordered
stream in ``hfgat.decisions``, audit records in ``ledger.audit``): each raises
``hfgat.errors.WireError`` naming the field, and its receiver drops and counts the
message."""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from typing import Any

import msgpack
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from hfgat.errors import WireError
from hfgat.identity import public_bytes

from hfgat import ed25519

MAX_VALUE = 64 * 1024
MAX_SALT = 64
MAX_SEQ = 2 ** 63
"""a record's sequence number is below this (it is signed as 8 bytes)"""
MAX_INDEX = 2 ** 53
"""sequence numbers, sizes and indices on the wire are below this (they are counted up
one at a time: no honest one gets near it, and every one fits the 8 bytes it is signed as)"""


# ---------------------------------------------------------------- field checks
def unpack_map(raw: bytes, what: str, max_bytes: int) -> dict:
    """A msgpack map of at most ``max_bytes`` bytes; WireError for anything else (too
    big, not msgpack, trailing bytes, another type)."""
    if not isinstance(raw, (bytes, bytearray)) or len(raw) > max_bytes:
        raise WireError(f"{what}: expected at most {max_bytes} bytes of msgpack")
    try:
        m = msgpack.unpackb(raw, raw=False)
    except Exception as exc:        # msgpack raises ValueError, TypeError and its own kinds
        raise WireError(f"{what}: not msgpack ({type(exc).__name__})") from None
    if not isinstance(m, dict):
        raise WireError(f"{what}: expected a map (got {type(m).__name__})")
    return m


def field(m: dict, name: str, what: str) -> Any:
    if name not in m:
        raise WireError(f"{what}: missing field {name!r}")
    return m[name]


def int_in(x: Any, what: str, lo: int, hi: int) -> int:
    """An integer (not a boolean) with lo <= x < hi."""
    if not isinstance(x, int) or isinstance(x, bool) or not lo <= x < hi:
        raise WireError(f"{what}: expected an integer in [{lo}, {hi}) (got {_show(x)})")
    return x


def finite(x: Any, what: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    """A finite number (not a boolean) with lo <= x <= hi."""
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not (math.isfinite(x) and lo <= x <= hi):
        raise WireError(f"{what}: expected a finite number in [{lo}, {hi}] (got {_show(x)})")
    return float(x)


def byte_string(x: Any, what: str, max_len: int | None = None, sizes: tuple[int, ...] | None = None) -> bytes:
    """Bytes of at most ``max_len`` bytes, or of one of the lengths ``sizes``."""
    if not isinstance(x, bytes) or (max_len is not None and len(x) > max_len) or (sizes is not None and len(x) not in sizes):
        want = f"of {' or '.join(map(str, sizes))} bytes" if sizes is not None else f"of at most {max_len} bytes"
        raise WireError(f"{what}: expected a byte string {want} (got {_show(x)})")
    return x


def text(x: Any, what: str, max_len: int) -> str:
    if not isinstance(x, str) or len(x) > max_len:
        raise WireError(f"{what}: expected a string of at most {max_len} characters (got {_show(x)})")
    return x


def list_of(x: Any, what: str, max_len: int, min_len: int = 0) -> list:
    if not isinstance(x, list) or not min_len <= len(x) <= max_len:
        raise WireError(f"{what}: expected a list of {min_len} to {max_len} items (got {_show(x)})")
    return x


def _show(x: Any) -> str:
    """A short description of a bad value for an error message (never its whole size)."""
    if isinstance(x, (bytes, str, list, dict)):
        return f"{type(x).__name__} of length {len(x)}"
    r = repr(x) if isinstance(x, (int, float, bool)) or x is None else type(x).__name__
    return r if len(r) <= 40 else r[:37] + "..."


# ---------------------------------------------------------------- records
class RecordError(Exception):
    """A record that must not be stored or returned; the message says why."""


class ForgedRecord(RecordError):
    """A record whose signature does not verify under its public key."""


def target(pub: bytes, salt: bytes = b"") -> bytes:
    return hashlib.sha256(pub + salt).digest()


def _signed_part(salt: bytes, seq: int, value: bytes) -> bytes:
    return b"hfgat-record/1|" + len(salt).to_bytes(2, "big") + salt + seq.to_bytes(8, "big") + value


@dataclass(frozen=True)
class Record:
    pub: bytes
    salt: bytes
    seq: int
    value: bytes
    sig: bytes

    @property
    def key(self) -> bytes:
        return target(self.pub, self.salt)

    def verify(self) -> None:
        if not (isinstance(self.pub, bytes) and len(self.pub) == 32 and isinstance(self.sig, bytes) and len(self.sig) == 64):
            raise RecordError("expected a 32-byte Ed25519 public key and a 64-byte signature")
        if not (isinstance(self.value, bytes) and len(self.value) <= MAX_VALUE and isinstance(self.salt, bytes)
                and len(self.salt) <= MAX_SALT and isinstance(self.seq, int) and not isinstance(self.seq, bool)
                and 0 <= self.seq < MAX_SEQ):
            raise RecordError(f"value at most {MAX_VALUE} bytes, salt at most {MAX_SALT}, 0 <= seq < 2**63")
        if not ed25519.verify(self.pub, self.sig, _signed_part(self.salt, self.seq, self.value)):
            raise ForgedRecord("bad signature")


def sign(key: Ed25519PrivateKey, value: bytes, seq: int, salt: bytes = b"") -> Record:
    return Record(public_bytes(key), salt, seq, value, key.sign(_signed_part(salt, seq, value)))


def accept_put(stored: Record | None, new: Record, key: bytes, cas: int | None = None) -> Record:
    """The record to keep after a put of ``new`` under ``key``; RecordError if refused."""
    new.verify()
    if new.key != key:
        raise RecordError("record stored under the wrong key (key = H(public key || salt))")
    if stored is not None:
        if cas is not None and cas != stored.seq:
            raise RecordError(f"compare-and-swap failed: stored seq {stored.seq}, expected {cas}")
        if new.seq <= stored.seq:
            raise RecordError(f"stale sequence number {new.seq} (stored {stored.seq})")
    elif cas is not None:
        raise RecordError("compare-and-swap on a missing record")
    return new


def validate_get(rec: Record, key: bytes) -> Record:
    """What a reader checks on every record a peer returns."""
    rec.verify()
    if rec.key != key:
        raise RecordError("record does not belong to the requested key")
    return rec
