"""The ledger's Ed25519 verification (libsodium) agrees with OpenSSL's (cryptography)
on signatures made by cryptography's keys, valid and tampered."""

import random

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from hfgat.ed25519 import verify
from hfgat.identity import public_bytes


def _openssl(pub: bytes, sig: bytes, msg: bytes) -> bool:
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey
    try:
        Ed25519PublicKey.from_public_bytes(pub).verify(sig, msg)
        return True
    except (InvalidSignature, ValueError):
        return False


def test_agrees_with_openssl_on_valid_and_tampered_signatures():
    rng = random.Random(5)
    seen = {True: 0, False: 0}
    for i in range(200):
        key = Ed25519PrivateKey.generate()
        pub = public_bytes(key)
        msg = rng.randbytes(rng.randrange(0, 300))
        sig = key.sign(msg)
        kind = i % 4
        if kind == 1:      # a flipped bit of the signature
            b = rng.randrange(64)
            sig = sig[:b] + bytes([sig[b] ^ (1 << rng.randrange(8))]) + sig[b + 1:]
        elif kind == 2:    # another message
            msg = msg + b"!"
        elif kind == 3:    # another key
            pub = public_bytes(Ed25519PrivateKey.generate())
        got = verify(pub, sig, msg)
        assert got == _openssl(pub, sig, msg)
        assert got == (kind == 0)
        seen[got] += 1
    assert seen[True] == 50 and seen[False] == 150


def test_malformed_inputs_are_refused_without_raising():
    key = Ed25519PrivateKey.generate()
    pub, sig = public_bytes(key), key.sign(b"m")
    assert verify(pub, sig, b"m")
    assert not verify(pub[:31], sig, b"m")
    assert not verify(pub, sig[:63], b"m")
    assert not verify(pub, sig + b"\0", b"m")
    assert not verify(b"\0" * 32, sig, b"m")          # not a valid key
    assert not verify("not bytes", sig, b"m")         # type: ignore[arg-type]
    assert not verify(pub, sig, None)                 # type: ignore[arg-type]
