"""Zero-knowledge compliance proofs (eq. 3) on ristretto255: Pedersen commitments and a
range proof made of Fiat-Shamir Schnorr OR proofs, one per base-4 digit, chained into a
Borromean ring signature (``RangeProof``), so a UAV proves "altitude under the cap" or
"speed under the limit" about a committed value without revealing it.

    C = v H + r G            G the group's base point, H = hash-to-group("HF-GAT/pedersen/H"):
                             nobody knows log_G H
    v in [0, 2^n)  <=>  C = sum C_i,  C_i commits to d_i 4^i with d_i in {0, 1, 2, 3}
                        (an OR proof over the four; the top digit a bit if n is odd);
                        C_{m-1} is derived from C and the others, not sent
    v <= cap       <=>  cap H - C commits to cap - v in [0, 2^n)  (blinding -r)

The value is on H and the blinding on G (as in Confidential Transactions and
Bulletproofs) because every Schnorr equation of the proofs is about a blinding: s G - e P
then takes libsodium's fixed-base multiplication, about three times faster than a
variable-base one, and the points j 4^i H the rings subtract are fixed (computed once);
docs/design-decisions.md has the measured gain.

The group is libsodium's (through ``rbcl``). Scalars are 32-byte little-endian mod l.
"""

from __future__ import annotations

import hashlib
import secrets
from dataclasses import dataclass

import rbcl

L = 2 ** 252 + 27742317777372353535851937790883648493
POINT = 32


def _s(x: int) -> bytes:
    return (x % L).to_bytes(32, "little")


def _i(b: bytes) -> int:
    return int.from_bytes(b, "little")


def mul(k: int, p: bytes) -> bytes:
    return rbcl.crypto_scalarmult_ristretto255_allow_scalar_zero(_s(k), p)


def base(k: int) -> bytes:
    return rbcl.crypto_scalarmult_ristretto255_base_allow_scalar_zero(_s(k))


def add(p: bytes, q: bytes) -> bytes:
    return rbcl.crypto_core_ristretto255_add(p, q)


def sub(p: bytes, q: bytes) -> bytes:
    return rbcl.crypto_core_ristretto255_sub(p, q)


G = base(1)
H = rbcl.crypto_core_ristretto255_from_hash(hashlib.sha512(b"HF-GAT/pedersen/H").digest())
IDENTITY = base(0)
_DIGITS: dict[int, tuple[bytes, bytes, bytes, bytes]] = {}
"""digit position i -> (0, 1, 2, 3) x 4^i H"""


def digit_points(i: int) -> tuple[bytes, bytes, bytes, bytes]:
    """j 4^i H for j = 0..3 (computed once per position)."""
    got = _DIGITS.get(i)
    if got is None:
        step = mul(4 ** i, H)
        got = _DIGITS[i] = (IDENTITY, step, add(step, step), add(add(step, step), step))
    return got


def value_point(v: int) -> bytes:
    """v H: the part of a commitment that the value makes (v public, e.g. a cap)."""
    return mul(v, H)


def rand_scalar() -> int:
    return secrets.randbelow(L - 1) + 1


def commit(v: int, r: int) -> bytes:
    """C = v H + r G."""
    return add(value_point(v), base(r))


def _challenge(*parts: bytes) -> int:
    h = hashlib.sha512()
    for p in parts:
        h.update(len(p).to_bytes(4, "big"))
        h.update(p)
    return _i(h.digest()) % L


def _valid_point(p: bytes) -> bool:
    return isinstance(p, (bytes, bytearray)) and len(p) == POINT and bool(rbcl.crypto_core_ristretto255_is_valid_point(p))


def _ring_sizes(bits: int) -> list[int]:
    """Members of each digit's ring: base-4 digits (4 members: 0, 1, 2, 3), the top one a
    bit (2 members) when ``bits`` is odd, so the proven range is exactly [0, 2^bits)."""
    m = (bits + 1) // 2
    return [4] * (m - 1) + [2 if bits % 2 else 4]


@dataclass(frozen=True)
class RangeProof:
    """A Borromean ring signature (Maxwell and Poelstra 2015, the range proofs of
    Confidential Transactions) over the digits of v in base 4: digit commitments
    C_i = d_i 4^i H + r_i G with sum r_i = r, so sum C_i = C; for each digit an OR proof
    over its ring of keys P_ij = C_i - j 4^i H (j = 0..3): a Schnorr proof for the one key
    whose G-discrete log the prover knows (r_i, at j = d_i), simulated for the others. The
    rings' challenge chains are closed by one shared Fiat-Shamir hash e0, so a proof is e0
    and one response per ring member: 80 bytes per bit with the digit commitments, half
    the 160 of per-bit CDS OR proofs (four responses and three challenges per 2 bits in a
    1-of-4 CDS proof would be 128). C_{m-1} is not sent: it is C minus the others."""

    bits: int
    commitments: tuple[bytes, ...]
    e0: int
    responses: tuple[tuple[int, ...], ...]

    def to_bytes(self) -> bytes:
        return (bytes([self.bits]) + b"".join(self.commitments) + _s(self.e0)
                + b"".join(_s(x) for ring in self.responses for x in ring))

    @classmethod
    def from_bytes(cls, b: bytes) -> "RangeProof":
        n = b[0] if b else 0
        if not 1 <= n <= 64:
            raise ValueError(f"a range proof has 1 to 64 bits (got {n})")
        sizes = _ring_sizes(n)
        want = 1 + (len(sizes) - 1) * POINT + 32 + 32 * sum(sizes)
        if len(b) != want:
            raise ValueError(f"range proof of {n} bits must be {want} bytes (got {len(b)})")
        cs = tuple(b[1 + POINT * i: 1 + POINT * (i + 1)] for i in range(len(sizes) - 1))
        off = 1 + POINT * (len(sizes) - 1)
        e0 = _i(b[off:off + 32])
        off += 32
        rings = []
        for size in sizes:
            rings.append(tuple(_i(b[off + 32 * j: off + 32 * (j + 1)]) for j in range(size)))
            off += 32 * size
        return cls(n, cs, e0, tuple(rings))


def _ring_message(c: bytes, cs: list[bytes], bits: int, ctx: bytes) -> bytes:
    """What every challenge of a range proof binds: the context, the commitment, the
    number of bits and every digit commitment."""
    h = hashlib.sha512(b"hfgat-range/borromean/2")
    for part in (ctx, c, bytes([bits]), *cs):
        h.update(len(part).to_bytes(4, "big"))
        h.update(part)
    return h.digest()


def _ring_keys(cs: list[bytes], sizes: list[int]) -> list[list[bytes]]:
    """P_ij = C_i - j 4^i H."""
    return [[ci] + [sub(ci, digit_points(i)[j]) for j in range(1, size)]
            for i, (ci, size) in enumerate(zip(cs, sizes))]


def _next_challenge(msg: bytes, r: bytes, i: int, j: int) -> int:
    return _challenge(b"ring", msg, r, i.to_bytes(2, "big"), bytes([j]))


def _first_challenge(msg: bytes, e0: int, i: int) -> int:
    return _challenge(b"start", msg, _s(e0), i.to_bytes(2, "big"))


def prove_range(v: int, r: int, c: bytes, bits: int, ctx: bytes) -> RangeProof:
    """v in [0, 2^bits) for C = v G + r H (the digit blindings sum to r)."""
    if not 1 <= bits <= 64:
        raise ValueError(f"a range proof has 1 to 64 bits (got {bits})")
    if not 0 <= v < 2 ** bits:
        raise ValueError(f"value {v} is outside [0, 2^{bits}): no honest proof exists")
    return _prove_digits(v, r, c, bits, ctx)


def _prove_digits(v: int, r: int, c: bytes, bits: int, ctx: bytes) -> RangeProof:
    """The prover's steps, without the range check (a test runs them on values out of
    range: the derived top commitment then falls outside its ring)."""
    sizes = _ring_sizes(bits)
    m = len(sizes)
    digits = [(v >> (2 * i)) & (size - 1) for i, size in enumerate(sizes)]
    rs = [rand_scalar() for _ in range(m - 1)]
    rs.append((r - sum(rs)) % L)
    cs = [add(digit_points(i)[d], base(ri)) for i, (d, ri) in enumerate(zip(digits, rs))]
    msg = _ring_message(c, cs[:-1], bits, ctx)
    keys = _ring_keys(cs, sizes)
    ks = [rand_scalar() for _ in range(m)]
    resp = [[0] * size for size in sizes]
    ends = []
    for i in range(m):      # from the known member to the ring's end
        R = base(ks[i])
        for j in range(digits[i] + 1, sizes[i]):
            e = _next_challenge(msg, R, i, j)
            resp[i][j] = rand_scalar()
            R = sub(base(resp[i][j]), mul(e, keys[i][j]))
        ends.append(R)
    e0 = _challenge(b"e0", msg, *ends)
    for i in range(m):      # from e0 round to the known member, which closes the ring
        e = _first_challenge(msg, e0, i)
        for j in range(digits[i]):
            resp[i][j] = rand_scalar()
            R = sub(base(resp[i][j]), mul(e, keys[i][j]))
            e = _next_challenge(msg, R, i, j + 1)
        resp[i][digits[i]] = (ks[i] + e * rs[i]) % L
    return RangeProof(bits, tuple(cs[:-1]), e0, tuple(tuple(x) for x in resp))


def verify_range(c: bytes, p: RangeProof, ctx: bytes) -> bool:
    if not (1 <= p.bits <= 64 and _valid_point(c)):
        return False
    sizes = _ring_sizes(p.bits)
    if (len(p.commitments) != len(sizes) - 1 or not all(_valid_point(ci) for ci in p.commitments)
            or [len(ring) for ring in p.responses] != sizes
            or not all(0 <= x < L for ring in p.responses for x in ring) or not 0 <= p.e0 < L):
        return False        # malformed, or non-canonical scalars (a malleated proof)
    acc = IDENTITY
    for ci in p.commitments:
        acc = add(acc, ci)
    cs = list(p.commitments) + [sub(c, acc)]
    msg = _ring_message(c, list(p.commitments), p.bits, ctx)
    keys = _ring_keys(cs, sizes)
    ends = []
    for i, size in enumerate(sizes):
        e = _first_challenge(msg, p.e0, i)
        for j in range(size):
            R = sub(base(p.responses[i][j]), mul(e, keys[i][j]))
            if j + 1 < size:
                e = _next_challenge(msg, R, i, j + 1)
        ends.append(R)
    return p.e0 == _challenge(b"e0", msg, *ends)


# ---------------------------------------------------------------- compliance rules
@dataclass(frozen=True)
class ComplianceProof:
    """Proof that a committed quantity (fixed-point, ``scale`` units per unit) is at most
    ``cap``: the commitment, the rule and a range proof of cap - value."""

    rule: str
    cap: int
    commitment: bytes
    range_proof: RangeProof

    def to_bytes(self) -> bytes:
        r = self.rule.encode()
        return bytes([len(r)]) + r + self.cap.to_bytes(8, "big") + self.commitment + self.range_proof.to_bytes()

    @classmethod
    def from_bytes(cls, b: bytes) -> "ComplianceProof":
        n = b[0]
        rule = b[1:1 + n].decode()
        cap = int.from_bytes(b[1 + n:9 + n], "big")
        c = b[9 + n:41 + n]
        return cls(rule, cap, c, RangeProof.from_bytes(b[41 + n:]))


def prove_at_most(rule: str, value: int, cap: int, bits: int, ctx: bytes) -> tuple[ComplianceProof, int]:
    """Commit to ``value`` and prove value <= cap (with cap - value < 2^bits). Returns the
    proof and the blinding (kept by the prover)."""
    r = rand_scalar()
    c = commit(value, r)
    derived = sub(value_point(cap), c)   # commits to cap - value with blinding -r
    rp = prove_range(cap - value, (-r) % L, derived, bits, ctx + rule.encode())
    return ComplianceProof(rule, cap, c, rp), r


def verify_at_most(p: ComplianceProof, ctx: bytes) -> bool:
    if not _valid_point(p.commitment):
        return False
    derived = sub(value_point(p.cap), p.commitment)
    return verify_range(derived, p.range_proof, ctx + p.rule.encode())


def bundle(proofs: list[ComplianceProof]) -> bytes:
    """Several rules' proofs of one event as one byte string (count, then each
    length-prefixed)."""
    if not 1 <= len(proofs) <= 255:
        raise ValueError("a bundle holds 1 to 255 proofs")
    out = bytearray([len(proofs)])
    for p in proofs:
        b = p.to_bytes()
        out += len(b).to_bytes(2, "big") + b
    return bytes(out)


def unbundle(b: bytes) -> list[ComplianceProof]:
    """The proofs of a bundle; a single proof's bytes (no count) are read as one."""
    try:
        n, pos, out = b[0], 1, []
        for _ in range(n):
            size = int.from_bytes(b[pos:pos + 2], "big")
            out.append(ComplianceProof.from_bytes(b[pos + 2:pos + 2 + size]))
            pos += 2 + size
        if pos == len(b) and out:
            return out
    except (ValueError, IndexError, UnicodeDecodeError):
        pass
    return [ComplianceProof.from_bytes(b)]


def verify_bundle(b: bytes, ctx: bytes) -> list[str]:
    """The rules proven (every proof verifies), or ValueError naming the failing rule."""
    proofs = unbundle(b)
    for p in proofs:
        if not verify_at_most(p, ctx):
            raise ValueError(f"the {p.rule} proof does not verify")
    return [p.rule for p in proofs]
