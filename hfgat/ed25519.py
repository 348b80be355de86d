"""Ed25519 signature verification through libsodium (PyNaCl).

Verification is the ledger's hot path: every peer checks the signature of every
hashgraph event, of every DHT request and record, and of every tree-head signature it
receives, and libsodium verifies in less than half the time of OpenSSL through
``cryptography`` (docs/design-decisions.md; ``hfgat bench ledger`` reports both as
``ed25519_verify_us``). Keys and signing stay with
``cryptography``: both implement RFC 8032, the keys and signatures are the same bytes.
Every peer verifies with this one function, so all honest peers agree on which
signatures are valid (libsodium refuses non-canonical and small-order encodings).
"""

from __future__ import annotations

from nacl.bindings import crypto_sign_open
from nacl.exceptions import BadSignatureError, CryptoError

PUBLIC_KEY = 32
SIGNATURE = 64


def verify(public_key: bytes, signature: bytes, message: bytes) -> bool:
    """True iff ``signature`` is a valid Ed25519 signature of ``message`` under the raw
    32-byte ``public_key``; False for any malformed input (never raises)."""
    if not (isinstance(public_key, bytes) and len(public_key) == PUBLIC_KEY
            and isinstance(signature, bytes) and len(signature) == SIGNATURE and isinstance(message, bytes)):
        return False
    try:
        crypto_sign_open(signature + message, public_key)
    except (BadSignatureError, CryptoError, ValueError, TypeError):
        return False
    return True
