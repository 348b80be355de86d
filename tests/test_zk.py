"""Pedersen commitments and Borromean range proofs (OR proofs per base-4 digit) on
ristretto255."""

import dataclasses

import pytest

from compliance.zk import (IDENTITY, ComplianceProof, H, G, L, RangeProof, add, base, commit, digit_points, mul,
                       prove_at_most, prove_range, rand_scalar, sub, value_point, verify_at_most, verify_range)


def test_commitments_are_homomorphic_and_hiding_keys_differ():
    r1, r2 = rand_scalar(), rand_scalar()
    assert add(commit(3, r1), commit(4, r2)) == commit(7, r1 + r2)
    assert commit(5, r1) != commit(5, r2)
    assert G != H
    # the value on H, the blinding on G: with no blinding a commitment is v H
    assert commit(5, 0) == value_point(5) == mul(5, H) and commit(0, r1) == base(r1)
    # the fixed digit points are j 4^i H
    for i in (0, 1, 7):
        assert digit_points(i) == (IDENTITY, mul(4 ** i, H), mul(2 * 4 ** i, H), mul(3 * 4 ** i, H))


@pytest.mark.parametrize("bits", [1, 2, 3, 11, 12])
def test_every_digit_of_every_range_verifies_and_the_range_is_exact(bits):
    """Odd bit counts end in a 2-member ring: 2^bits itself is out of range."""
    for v in sorted({0, 1, 2, 3, 2 ** bits // 3, 2 ** bits - 2, 2 ** bits - 1} & set(range(2 ** bits))):
        r = rand_scalar()
        c = commit(v, r)
        assert verify_range(c, prove_range(v, r, c, bits, b"ctx"), b"ctx"), (bits, v)
    with pytest.raises(ValueError, match="outside"):
        prove_range(2 ** bits, 1, commit(2 ** bits, 1), bits, b"ctx")


def test_the_provers_steps_on_a_value_out_of_range_do_not_verify():
    """Run on v >= 2^bits (or a negative v, i.e. l - k), the prover's steps commit to the
    low digits; the top commitment the verifier derives, C minus the others, then commits
    to more than a digit, which no member of its ring matches."""
    from compliance.zk import _prove_digits

    for bits, v in ((4, 16), (4, 21), (5, 32), (12, 5000), (12, L - 1), (11, L - 300)):
        r = rand_scalar()
        c = commit(v, r)
        assert not verify_range(c, _prove_digits(v, r, c, bits, b"ctx"), b"ctx"), (bits, v)
        w = v % 2 ** bits                                       # the same steps in range do
        assert verify_range(commit(w, r), _prove_digits(w, r, commit(w, r), bits, b"ctx"), b"ctx")


def test_range_proof_verifies_and_tampering_fails():
    r = rand_scalar()
    c = commit(40000, r)
    p = prove_range(40000, r, c, 16, b"ctx")
    assert verify_range(c, p, b"ctx")
    assert not verify_range(commit(40001, r), p, b"ctx")
    for pos in (1, 40, 1 + 7 * 32 + 5, len(p.to_bytes()) - 1):    # a commitment, e0, a response
        raw = bytearray(p.to_bytes())
        raw[pos] ^= 1
        try:
            tampered = RangeProof.from_bytes(bytes(raw))
        except ValueError:
            continue
        assert not verify_range(c, tampered, b"ctx"), pos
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
    rp = p.range_proof
    derived = sub(value_point(1200), p.commitment)
    assert verify_range(derived, rp, b"espeed_cms")
    # the same values mod l, not canonical: a malleated proof is refused
    ring0 = (rp.responses[0][0] + L,) + rp.responses[0][1:]
    assert not verify_range(derived, dataclasses.replace(rp, responses=(ring0,) + rp.responses[1:]), b"espeed_cms")
    assert not verify_range(derived, dataclasses.replace(rp, e0=rp.e0 + L), b"espeed_cms")
    # each part tampered
    assert not verify_range(derived, dataclasses.replace(rp, e0=(rp.e0 + 1) % L), b"espeed_cms")
    ring_last = rp.responses[-1][:-1] + ((rp.responses[-1][-1] + 1) % L,)
    assert not verify_range(derived, dataclasses.replace(rp, responses=rp.responses[:-1] + (ring_last,)), b"espeed_cms")
    assert not verify_range(derived, dataclasses.replace(rp, commitments=rp.commitments[1:] + rp.commitments[:1]),
                            b"espeed_cms")
    assert not verify_range(derived, dataclasses.replace(rp, bits=11), b"espeed_cms")   # another ring layout


def test_range_proof_size_and_a_proof_for_another_commitment():
    r = rand_scalar()
    c = commit(1234, r)
    p = prove_range(1234, r, c, 16, b"ctx")
    # 8 digits: 7 commitments (the top one is derived), e0, 4 responses per digit
    assert len(p.to_bytes()) == 1 + 7 * 32 + 32 + 8 * 4 * 32
    assert RangeProof.from_bytes(p.to_bytes()) == p
    assert not verify_range(commit(1234, r + 1), p, b"ctx")       # derives another top commitment
    with pytest.raises(ValueError, match="must be"):
        RangeProof.from_bytes(p.to_bytes() + b"\x00")


def test_a_critical_event_proves_both_rules_with_as_many_bits_as_the_caps_need():
    import msgpack

    from compliance.entry import NonCompliant, cap_bits, critical_event
    from hfgat.identity import uav_key
    from compliance.zk import unbundle, verify_bundle

    assert (cap_bits(4000), cap_bits(1500), cap_bits(4096), cap_bits(0)) == (12, 11, 13, 1)
    m = msgpack.unpackb(critical_event(uav_key(1, 3), 3, 5.0, "reflexive", 399.9, 14.99, 400.0, 15.0), raw=False)
    assert verify_bundle(m["proof"], m["event"].encode()) == ["altitude_dm", "speed_cm_s"]
    assert [p.range_proof.bits for p in unbundle(m["proof"])] == [12, 11]
    with pytest.raises(NonCompliant, match="altitude"):
        critical_event(uav_key(1, 3), 3, 5.0, "reflexive", 400.2, 10.0, 400.0, 15.0)
