"""Zero-knowledge compliance proofs (eq. 3) on ristretto255: Pedersen commitments,
Fiat-Shamir Schnorr OR proofs (Cramer-Damgard-Schoenmakers) per bit, and a bit-
decomposition range proof, so a UAV proves "altitude under the cap" or "speed under the
limit" about a committed value without revealing it.

    C = v G + r H            H = hash-to-group("HF-GAT/pedersen/H"): nobody knows log_G H
    v in [0, 2^n)  <=>  C = sum 2^i C_i,  each C_i commits to a bit (OR proof);
                        C_{n-1} is derived from C and the others, not sent
    v <= cap       <=>  cap G - C commits to cap - v in [0, 2^n)  (blinding -r)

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


def rand_scalar() -> int:
    return secrets.randbelow(L - 1) + 1


def commit(v: int, r: int) -> bytes:
    return add(base(v), mul(r, H))


def _challenge(*parts: bytes) -> int:
    h = hashlib.sha512()
    for p in parts:
        h.update(len(p).to_bytes(4, "big"))
        h.update(p)
    return _i(h.digest()) % L


def _valid_point(p: bytes) -> bool:
    return isinstance(p, (bytes, bytearray)) and len(p) == POINT and bool(rbcl.crypto_core_ristretto255_is_valid_point(p))


@dataclass(frozen=True)
class BitProof:
    """A CDS OR proof in challenge form: the challenges and responses of both branches
    (128 bytes); the verifier recomputes the commitments a0, a1 from them and checks that
    the challenges add up to the Fiat-Shamir hash (the commitment form, a0 a1 c0 z0 z1,
    is 160 bytes and costs the same)."""

    c0: int
    c1: int
    z0: int
    z1: int

    def to_bytes(self) -> bytes:
        return _s(self.c0) + _s(self.c1) + _s(self.z0) + _s(self.z1)

    @classmethod
    def from_bytes(cls, b: bytes) -> "BitProof":
        return cls(*(_i(b[32 * k:32 * (k + 1)]) for k in range(4)))


def prove_bit(bit: int, r: int, c: bytes, ctx: bytes) -> BitProof:
    """OR proof that C = r H (bit 0) or C - G = r H (bit 1)."""
    targets = (c, sub(c, G))
    k = rand_scalar()
    fake = 1 - bit
    c_f, z_f = rand_scalar(), rand_scalar()
    a = [b"", b""]
    a[bit] = mul(k, H)
    a[fake] = sub(mul(z_f, H), mul(c_f, targets[fake]))
    ch = _challenge(b"bit/2", ctx, c, a[0], a[1])
    cs, zs = [0, 0], [0, 0]
    cs[bit], zs[bit] = (ch - c_f) % L, (k + (ch - c_f) * r) % L
    cs[fake], zs[fake] = c_f, z_f
    return BitProof(cs[0], cs[1], zs[0], zs[1])


def verify_bit(c: bytes, p: BitProof, ctx: bytes) -> bool:
    if not all(0 <= x < L for x in (p.c0, p.c1, p.z0, p.z1)):
        return False        # non-canonical scalars (a malleated proof)
    a0 = sub(mul(p.z0, H), mul(p.c0, c))
    a1 = sub(mul(p.z1, H), mul(p.c1, sub(c, G)))
    return (p.c0 + p.c1) % L == _challenge(b"bit/2", ctx, c, a0, a1)


BIT_PROOF = 128


@dataclass(frozen=True)
class RangeProof:
    """Bit commitments C_0 .. C_{n-2} and n bit proofs; C_{n-1} is not sent, the
    verifier derives it from C = sum 2^i C_i (the group has prime order, so 2^(n-1) is
    invertible), which also makes the sum hold by construction."""

    bits: int
    commitments: tuple[bytes, ...]
    proofs: tuple[BitProof, ...]

    def to_bytes(self) -> bytes:
        return bytes([self.bits]) + b"".join(self.commitments) + b"".join(p.to_bytes() for p in self.proofs)

    @classmethod
    def from_bytes(cls, b: bytes) -> "RangeProof":
        n = b[0]
        want = 1 + (n - 1) * POINT + n * BIT_PROOF
        if not 1 <= n <= 64 or len(b) != want:
            raise ValueError(f"range proof of {n} bits must be {want} bytes (got {len(b)}; 1 to 64 bits)")
        cs = tuple(b[1 + POINT * i: 1 + POINT * (i + 1)] for i in range(n - 1))
        off = 1 + POINT * (n - 1)
        ps = tuple(BitProof.from_bytes(b[off + BIT_PROOF * i: off + BIT_PROOF * (i + 1)]) for i in range(n))
        return cls(n, cs, ps)


def _last_commitment(c: bytes, cs: tuple[bytes, ...], bits: int) -> bytes:
    """C_{n-1} = (C - sum_{i < n-1} 2^i C_i) / 2^(n-1) (the sum by doubling, Horner)."""
    acc = IDENTITY
    for ci in reversed(cs):
        acc = add(add(acc, acc), ci)
    return mul(pow(1 << (bits - 1), -1, L), sub(c, acc))


def prove_range(v: int, r: int, c: bytes, bits: int, ctx: bytes) -> RangeProof:
    """v in [0, 2^bits) for C = v G + r H; the bit blindings sum (weighted) to r."""
    if not 0 <= v < 2 ** bits:
        raise ValueError(f"value {v} is outside [0, 2^{bits}): no honest proof exists")
    rs = [rand_scalar() for _ in range(bits - 1)]
    acc = sum((1 << i) * ri for i, ri in enumerate(rs)) % L
    last = ((r - acc) * pow(1 << (bits - 1), -1, L)) % L
    rs.append(last)
    cs, ps = [], []
    for i in range(bits):
        b = (v >> i) & 1
        ci = commit(b, rs[i])
        cs.append(ci)
        ps.append(prove_bit(b, rs[i], ci, ctx + i.to_bytes(2, "big")))
    return RangeProof(bits, tuple(cs[:-1]), tuple(ps))


def verify_range(c: bytes, p: RangeProof, ctx: bytes) -> bool:
    if (not _valid_point(c) or not 1 <= p.bits <= 64 or len(p.commitments) != p.bits - 1
            or len(p.proofs) != p.bits or not all(_valid_point(ci) for ci in p.commitments)):
        return False
    cs = p.commitments + (_last_commitment(c, p.commitments, p.bits),)
    return all(verify_bit(ci, p.proofs[i], ctx + i.to_bytes(2, "big")) for i, ci in enumerate(cs))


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
    derived = sub(base(cap), c)          # commits to cap - value with blinding -r
    rp = prove_range(cap - value, (-r) % L, derived, bits, ctx + rule.encode())
    return ComplianceProof(rule, cap, c, rp), r


def verify_at_most(p: ComplianceProof, ctx: bytes) -> bool:
    if not _valid_point(p.commitment):
        return False
    derived = sub(base(p.cap), p.commitment)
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
