"""Zero-knowledge compliance proofs (eq. 3) on ristretto255: Pedersen commitments,
Fiat-Shamir Schnorr OR proofs (Cramer-Damgard-Schoenmakers) per bit, and a bit-
decomposition range proof, so a UAV proves "altitude under the cap" or "speed under the
limit" about a committed value without revealing it.

    C = v G + r H            H = hash-to-group("HF-GAT/pedersen/H"): nobody knows log_G H
    v in [0, 2^n)  <=>  C = sum 2^i C_i,  each C_i commits to a bit (OR proof)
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
    a0: bytes
    a1: bytes
    c0: int
    z0: int
    z1: int

    def to_bytes(self) -> bytes:
        return self.a0 + self.a1 + _s(self.c0) + _s(self.z0) + _s(self.z1)

    @classmethod
    def from_bytes(cls, b: bytes) -> "BitProof":
        return cls(b[0:32], b[32:64], _i(b[64:96]), _i(b[96:128]), _i(b[128:160]))


def prove_bit(bit: int, r: int, c: bytes, ctx: bytes) -> BitProof:
    """OR proof that C = r H (bit 0) or C - G = r H (bit 1)."""
    targets = (c, sub(c, G))
    k = rand_scalar()
    fake = 1 - bit
    c_f, z_f = rand_scalar(), rand_scalar()
    a = [b"", b""]
    a[bit] = mul(k, H)
    a[fake] = sub(mul(z_f, H), mul(c_f, targets[fake]))
    ch = _challenge(b"bit", ctx, c, a[0], a[1])
    c_b = (ch - c_f) % L
    z_b = (k + c_b * r) % L
    cs = [0, 0]
    zs = [0, 0]
    cs[bit], zs[bit] = c_b, z_b
    cs[fake], zs[fake] = c_f, z_f
    return BitProof(a[0], a[1], cs[0], zs[0], zs[1])


def verify_bit(c: bytes, p: BitProof, ctx: bytes) -> bool:
    if not (_valid_point(p.a0) and _valid_point(p.a1)):
        return False
    ch = _challenge(b"bit", ctx, c, p.a0, p.a1)
    c1 = (ch - p.c0) % L
    ok0 = mul(p.z0, H) == add(p.a0, mul(p.c0, c))
    ok1 = mul(p.z1, H) == add(p.a1, mul(c1, sub(c, G)))
    return ok0 and ok1


@dataclass(frozen=True)
class RangeProof:
    bits: int
    commitments: tuple[bytes, ...]
    proofs: tuple[BitProof, ...]

    def to_bytes(self) -> bytes:
        return bytes([self.bits]) + b"".join(self.commitments) + b"".join(p.to_bytes() for p in self.proofs)

    @classmethod
    def from_bytes(cls, b: bytes) -> "RangeProof":
        n = b[0]
        if len(b) != 1 + n * (32 + 160):
            raise ValueError(f"range proof of {n} bits must be {1 + n * 192} bytes (got {len(b)})")
        cs = tuple(b[1 + 32 * i: 33 + 32 * i] for i in range(n))
        off = 1 + 32 * n
        ps = tuple(BitProof.from_bytes(b[off + 160 * i: off + 160 * (i + 1)]) for i in range(n))
        return cls(n, cs, ps)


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
    return RangeProof(bits, tuple(cs), tuple(ps))


def verify_range(c: bytes, p: RangeProof, ctx: bytes) -> bool:
    if not _valid_point(c) or len(p.commitments) != p.bits or len(p.proofs) != p.bits or not 1 <= p.bits <= 64:
        return False
    total = IDENTITY
    for i, ci in enumerate(p.commitments):
        if not _valid_point(ci) or not verify_bit(ci, p.proofs[i], ctx + i.to_bytes(2, "big")):
            return False
        total = add(total, mul(1 << i, ci))
    return total == c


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
