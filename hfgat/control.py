"""The run's control key: who may start a mission, report its progress and end it.

The launcher makes a fresh Ed25519 key for every run (random, not derived from the seed,
so knowing the seed does not help a forger). It signs ``ctl/start``; the world, which
gets the private key in its config file (mode 600), signs ``ctl/progress`` and
``ctl/done``. Every other process gets only the public key and refuses unsigned or
wrongly signed control messages. This stands until the authenticated transport of
per-role identities exists; it binds each signature to the run and the message kind."""

from __future__ import annotations

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey
from cryptography.hazmat.primitives.serialization import Encoding, PrivateFormat, PublicFormat, NoEncryption

from .errors import ConfigError

_TAG = b"hfgat-control-v1"


class ControlKey:
    """Signs (with the private half) and checks (with the public half) control messages
    of one run. ``base`` is the run's key root, so a signature never counts in another run."""

    def __init__(self, base: str, public_hex: str, private_hex: str = "") -> None:
        try:
            self._pub = Ed25519PublicKey.from_public_bytes(bytes.fromhex(public_hex))
            self._key = Ed25519PrivateKey.from_private_bytes(bytes.fromhex(private_hex)) if private_hex else None
        except ValueError:
            raise ConfigError("control key: expected 32-byte Ed25519 keys in hex") from None
        if self._key is not None and _raw_public(self._key) != bytes.fromhex(public_hex):
            raise ConfigError("control key: the private key does not match the public key")
        self.base = base

    @classmethod
    def generate(cls, base: str) -> "ControlKey":
        key = Ed25519PrivateKey.generate()
        return cls.from_private(base, key.private_bytes(Encoding.Raw, PrivateFormat.Raw, NoEncryption()).hex())

    @classmethod
    def from_private(cls, base: str, private_hex: str) -> "ControlKey":
        """Both halves from the private key (hex)."""
        try:
            key = Ed25519PrivateKey.from_private_bytes(bytes.fromhex(private_hex))
        except ValueError:
            raise ConfigError("control key: expected a 32-byte Ed25519 private key in hex") from None
        return cls(base, _raw_public(key).hex(), private_hex)

    @property
    def public_hex(self) -> str:
        return self._pub.public_bytes(Encoding.Raw, PublicFormat.Raw).hex()

    @property
    def private_hex(self) -> str:
        if self._key is None:
            raise ValueError("this control key holds only the public half")
        return self._key.private_bytes(Encoding.Raw, PrivateFormat.Raw, NoEncryption()).hex()

    def _part(self, kind: str, src: str, body: bytes) -> bytes:
        return b"|".join((_TAG, self.base.encode(), kind.encode(), src.encode(), body))

    def sign(self, kind: str, src: str, body: bytes) -> bytes:
        if self._key is None:
            raise ValueError("this control key holds only the public half")
        return self._key.sign(self._part(kind, src, body))

    def verify(self, kind: str, src: str, body: bytes, sig: bytes) -> bool:
        try:
            self._pub.verify(sig, self._part(kind, src, body))
        except (InvalidSignature, TypeError, ValueError):
            return False
        return True


def _raw_public(key: Ed25519PrivateKey) -> bytes:
    return key.public_key().public_bytes(Encoding.Raw, PublicFormat.Raw)
