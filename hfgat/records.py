"""Signed mutable records of the DHT, in the manner of BitTorrent's BEP 44: a record is
stored under target = SHA-256(public key || salt), carries a sequence
number and an Ed25519 signature over (salt, seq, value), and is validated on put and on
get. A put must carry a higher sequence number than the stored record (a stale one is
rejected) and, with compare-and-swap, name the sequence number it replaces.

The record is a message of the core: ledger peers store it, the DHT's RPCs carry it
(``hfgat.dht_wire``), and ``hfgat audit`` reads it."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from . import ed25519
from .identity import public_bytes

MAX_VALUE = 64 * 1024
MAX_SALT = 64
MAX_SEQ = 2 ** 63
"""a record's sequence number is below this (it is signed as 8 bytes)"""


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
