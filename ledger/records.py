"""Signed mutable records of the DHT, in the manner of BitTorrent's BEP 44: a record is
stored under target = SHA-256(public key || salt), carries a sequence
number and an Ed25519 signature over (salt, seq, value), and is validated on put and on
get. A put must carry a higher sequence number than the stored record (a stale one is
rejected) and, with compare-and-swap, name the sequence number it replaces."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from hfgat.identity import public_bytes

from . import ed25519

MAX_VALUE = 64 * 1024


class RecordError(Exception):
    """A record that must not be stored or returned; the message says why."""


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
        if len(self.pub) != 32 or len(self.sig) != 64:
            raise RecordError("expected a 32-byte Ed25519 public key and a 64-byte signature")
        if len(self.value) > MAX_VALUE or len(self.salt) > 64 or self.seq < 0:
            raise RecordError(f"value at most {MAX_VALUE} bytes, salt at most 64, seq >= 0")
        if not ed25519.verify(self.pub, self.sig, _signed_part(self.salt, self.seq, self.value)):
            raise RecordError("bad signature")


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
