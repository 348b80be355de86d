"""Bounded field checks for the msgpack maps of the ledger's, the DHT's and the ordered
stream's messages (``unpack_map``, ``int_in``, ``byte_string``, ``text``, ``list_of``,
``finite``): each returns the value or raises ``hfgat.errors.WireError`` naming the field,
and the receiver drops and counts the message. The swarm's messages (``hfgat.wire``)
have checks of their own, shaped for numeric arrays."""

from __future__ import annotations

import math
from typing import Any

import msgpack

from .errors import WireError

MAX_INDEX = 2 ** 53
"""sequence numbers, sizes and indices on the wire are below this (they are counted up
one at a time: no honest one gets near it, and every one fits the 8 bytes it is signed as)"""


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
