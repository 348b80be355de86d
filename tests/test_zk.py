"""Pedersen commitments, OR proofs and range proofs on ristretto255."""

import pytest

from ledger.zk import (BitProof, ComplianceProof, H, G, commit, prove_at_most, prove_bit, prove_range, rand_scalar,
                       verify_at_most, verify_bit, verify_range)


def test_commitments_are_homomorphic_and_hiding_keys_differ():
    r1, r2 = rand_scalar(), rand_scalar()
    from ledger.zk import add
    assert add(commit(3, r1), commit(4, r2)) == commit(7, r1 + r2)
    assert commit(5, r1) != commit(5, r2)
    assert G != H


@pytest.mark.parametrize("bit", [0, 1])
def test_bit_proofs(bit):
    r = rand_scalar()
    c = commit(bit, r)
    p = prove_bit(bit, r, c, b"ctx")
    assert verify_bit(c, p, b"ctx")
    assert not verify_bit(c, p, b"other context")
    assert not verify_bit(commit(2, r), prove_bit(bit, r, commit(2, r), b"ctx"), b"ctx")  # 2 is no bit


def test_range_proof_verifies_and_tampering_fails():
    r = rand_scalar()
    c = commit(40000, r)
    p = prove_range(40000, r, c, 16, b"ctx")
    assert verify_range(c, p, b"ctx")
    assert not verify_range(commit(40001, r), p, b"ctx")
    raw = bytearray(p.to_bytes())
    raw[40] ^= 1
    from ledger.zk import RangeProof
    assert not verify_range(c, RangeProof.from_bytes(bytes(raw)), b"ctx")
    with pytest.raises(ValueError):
        prove_range(70000, r, commit(70000, r), 16, b"ctx")   # out of range: no honest proof


def test_altitude_under_the_cap_and_a_forged_cap():
    ctx = b"uav 7 | t 12.3 | reflexive"
    p, _ = prove_at_most("altitude_dm", 1234, 1500, 16, ctx)
    assert verify_at_most(p, ctx)
    back = ComplianceProof.from_bytes(p.to_bytes())
    assert back == p and verify_at_most(back, ctx)
    forged = ComplianceProof(p.rule, 1000, p.commitment, p.range_proof)   # claim a lower cap
    assert not verify_at_most(forged, ctx)
    assert not verify_at_most(p, b"another event")
    with pytest.raises(ValueError):
        prove_at_most("altitude_dm", 1600, 1500, 16, ctx)                  # above the cap


def test_speed_rule_and_malformed_bytes():
    p, _ = prove_at_most("speed_cms", 950, 1200, 12, b"e")
    assert verify_at_most(p, b"e")
    with pytest.raises(ValueError):
        ComplianceProof.from_bytes(p.to_bytes()[:-5])
    bad = BitProof(b"\x00" * 31 + b"\x01", b"\x00" * 32, 1, 2, 3)
    assert not verify_bit(commit(0, 1), bad, b"e")
