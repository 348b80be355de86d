import pytest
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from hfgat.records import Record, RecordError, accept_put, sign, validate_get


def test_put_get_sequence_and_compare_and_swap():
    k = Ed25519PrivateKey.generate()
    r1 = sign(k, b"proof-1", 1, b"audit")
    key = r1.key
    assert accept_put(None, r1, key) == r1
    r2 = sign(k, b"proof-2", 2, b"audit")
    assert accept_put(r1, r2, key, cas=1) == r2
    with pytest.raises(RecordError, match="stale"):
        accept_put(r2, sign(k, b"old", 2, b"audit"), key)
    with pytest.raises(RecordError, match="compare-and-swap"):
        accept_put(r2, sign(k, b"x", 3, b"audit"), key, cas=1)
    assert validate_get(r2, key) == r2


def test_bad_signature_forged_value_and_wrong_key_are_rejected_on_put_and_get():
    k, other = Ed25519PrivateKey.generate(), Ed25519PrivateKey.generate()
    r = sign(k, b"value", 1)
    forged = Record(r.pub, r.salt, r.seq, b"forged value", r.sig)
    bad_sig = Record(r.pub, r.salt, r.seq, r.value, bytes(64))
    for bad in (forged, bad_sig):
        with pytest.raises(RecordError, match="signature"):
            accept_put(None, bad, r.key)
        with pytest.raises(RecordError, match="signature"):
            validate_get(bad, r.key)
    hijack = sign(other, b"mine now", 5)
    with pytest.raises(RecordError, match="wrong key"):
        accept_put(r, hijack, r.key)
    with pytest.raises(RecordError, match="does not belong"):
        validate_get(hijack, r.key)
