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
    bad = BitProof(1, 2, 3, 4)
    assert not verify_bit(commit(0, 1), bad, b"e")
    r = rand_scalar()
    good = prove_bit(1, r, commit(1, r), b"e")
    from ledger.zk import L
    assert verify_bit(commit(1, r), good, b"e")
    malleated = BitProof(good.c0 + L, good.c1, good.z0, good.z1)     # the same value mod l
    assert not verify_bit(commit(1, r), malleated, b"e")


def test_range_proof_size_and_a_proof_for_another_commitment():
    from ledger.zk import RangeProof
    r = rand_scalar()
    c = commit(1234, r)
    p = prove_range(1234, r, c, 16, b"ctx")
    assert len(p.to_bytes()) == 1 + 15 * 32 + 16 * 128          # the top bit's commitment is derived
    assert RangeProof.from_bytes(p.to_bytes()) == p
    assert not verify_range(commit(1234, r + 1), p, b"ctx")       # derives another top commitment
    with pytest.raises(ValueError, match="must be"):
        RangeProof.from_bytes(p.to_bytes() + b"\x00")


def test_a_critical_event_proves_both_rules_with_as_many_bits_as_the_caps_need():
    import msgpack

    from agents.compliance import NonCompliant, cap_bits, critical_event, uav_key
    from ledger.zk import unbundle, verify_bundle

    assert (cap_bits(4000), cap_bits(1500), cap_bits(4096), cap_bits(0)) == (12, 11, 13, 1)
    m = msgpack.unpackb(critical_event(uav_key(1, 3), 3, 5.0, "reflexive", 399.9, 14.99, 400.0, 15.0), raw=False)
    assert verify_bundle(m["proof"], m["event"].encode()) == ["altitude_dm", "speed_cm_s"]
    assert [p.range_proof.bits for p in unbundle(m["proof"])] == [12, 11]
    with pytest.raises(NonCompliant, match="altitude"):
        critical_event(uav_key(1, 3), 3, 5.0, "reflexive", 400.2, 10.0, 400.0, 15.0)
