"""Ed25519 identities of a run's ledger peers and regional authorities.

In a local run every key is derived from the run seed: runs are reproducible and every
process is ours. Whoever knows the seed can sign as anyone, so processes on several
hosts load real keys from files (``load_key``; ``hfgat ledger-keys`` makes them)."""

from __future__ import annotations

import hashlib
import json
import os
import stat
from pathlib import Path

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
from cryptography.hazmat.primitives.serialization import Encoding, PublicFormat

from .errors import ConfigError


def _derived(label: str) -> Ed25519PrivateKey:
    return Ed25519PrivateKey.from_private_bytes(hashlib.sha256(label.encode()).digest())


def peer_key(run_seed: int, index: int) -> Ed25519PrivateKey:
    """Ledger peer ``index``'s key in a local run."""
    return _derived(f"hfgat-ledger|{run_seed}|{index}")


def region_key(run_seed: int, region: int) -> Ed25519PrivateKey:
    """Region ``region``'s authority in a local run: its active and standby servers sign
    the decisions they propose with it (one key, so that the same decision from both is
    the same transaction, which the ledger orders once)."""
    return _derived(f"hfgat-region|{run_seed}|{region}")


def uav_key(run_seed: int, uav: int) -> Ed25519PrivateKey:
    """UAV ``uav``'s key in a local run (it signs its critical events' proofs)."""
    return _derived(f"hfgat-uav|{run_seed}|{uav}")


def public_bytes(key: Ed25519PrivateKey) -> bytes:
    return key.public_key().public_bytes(Encoding.Raw, PublicFormat.Raw)


MAX_KEY_FILE_BYTES = 4 << 20
"""a key or key-list file larger than this is not one ``hfgat ledger-keys`` or a run
writes (a list of 2000 UAV keys is about 136 KB), and is not read"""


def _read_small(path, what: str) -> bytes:
    """A regular file's bytes, at most MAX_KEY_FILE_BYTES (a FIFO or device would block or
    never end); ConfigError naming ``what`` otherwise."""
    try:
        st = os.stat(path)
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError(f"{what}: {path} is not a regular file")
        if st.st_size > MAX_KEY_FILE_BYTES:
            raise ConfigError(f"{what}: {path} has {st.st_size} bytes, more than a key file's {MAX_KEY_FILE_BYTES}")
        return Path(path).read_bytes()
    except OSError as exc:
        raise ConfigError(f"{what}: cannot read {path} ({exc.strerror})") from None


def load_key(path: str, what: str = "key_file") -> Ed25519PrivateKey:
    """An Ed25519 private key from a file: PEM (PKCS #8, unencrypted, as ``hfgat
    ledger-keys`` writes) or the raw 32-byte seed. ConfigError naming what is wrong."""
    from cryptography.hazmat.primitives.serialization import load_pem_private_key

    data = _read_small(path, what)
    if len(data) == 32:
        return Ed25519PrivateKey.from_private_bytes(data)
    try:
        key = load_pem_private_key(data, password=None)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{what}: {path} is neither a PEM private key nor 32 raw bytes ({exc})") from None
    if not isinstance(key, Ed25519PrivateKey):
        raise ConfigError(f"{what}: {path} holds a {type(key).__name__}, not an Ed25519 key")
    return key


def public_keys(hexes, what: str = "ledger_keys") -> list[bytes]:
    """Ed25519 public keys from a config's hex strings; ConfigError naming ``what``."""
    try:
        keys = [bytes.fromhex(h) for h in hexes]
    except (TypeError, ValueError):
        raise ConfigError(f"{what}: expected Ed25519 public keys as 64-digit hex strings") from None
    if any(len(k) != 32 for k in keys):
        raise ConfigError(f"{what}: every key must be 32 bytes (64 hex digits)")
    return keys


def key_list_file(path, what: str) -> tuple[str, ...]:
    """The hex public keys of a JSON list file (members.json, peers.json, uavs.json),
    each checked; ConfigError naming ``what`` and the file otherwise."""
    data = _read_small(path, what)
    try:
        hexes = json.loads(data.decode())
        if not isinstance(hexes, list) or not all(isinstance(k, str) for k in hexes):
            raise ValueError("not a list of strings")
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise ConfigError(f"{what}: {path} is not a readable JSON list of hex public keys ({exc})") from None
    public_keys(hexes, what)
    return tuple(hexes)
