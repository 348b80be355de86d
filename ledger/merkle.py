"""RFC 9162 (Certificate Transparency 2.0) Merkle tree: tree heads, inclusion and
consistency proofs, and their verification, as pure functions (section 2.1).

    MTH({}) = SHA-256()
    MTH({d0}) = SHA-256(0x00 || d0)
    MTH(D[n]) = SHA-256(0x01 || MTH(D[0:k]) || MTH(D[k:n])), k the largest power of 2 < n
"""

from __future__ import annotations

import hashlib


def _h(b: bytes) -> bytes:
    return hashlib.sha256(b).digest()


def leaf_hash(data: bytes) -> bytes:
    return _h(b"\x00" + data)


def node_hash(left: bytes, right: bytes) -> bytes:
    return _h(b"\x01" + left + right)


def _split(n: int) -> int:
    """The largest power of two smaller than n (n >= 2)."""
    k = 1
    while k * 2 < n:
        k *= 2
    return k


def root_from_hashes(hashes: list[bytes]) -> bytes:
    n = len(hashes)
    if n == 0:
        return _h(b"")
    if n == 1:
        return hashes[0]
    k = _split(n)
    return node_hash(root_from_hashes(hashes[:k]), root_from_hashes(hashes[k:]))


def mth(leaves: list[bytes]) -> bytes:
    """Merkle tree hash of the leaf inputs."""
    return root_from_hashes([leaf_hash(d) for d in leaves])


def inclusion_path(m: int, hashes: list[bytes]) -> list[bytes]:
    """PATH(m, D[n]) of RFC 9162 2.1.3.1, on leaf hashes."""
    n = len(hashes)
    if not 0 <= m < n:
        raise ValueError(f"leaf index must be in [0, {n}) (got {m})")
    if n == 1:
        return []
    k = _split(n)
    if m < k:
        return inclusion_path(m, hashes[:k]) + [root_from_hashes(hashes[k:])]
    return inclusion_path(m - k, hashes[k:]) + [root_from_hashes(hashes[:k])]


def consistency_proof(m: int, hashes: list[bytes]) -> list[bytes]:
    """PROOF(m, D[n]) of RFC 9162 2.1.4.1, on leaf hashes."""
    n = len(hashes)
    if not 0 < m <= n:
        raise ValueError(f"old size must be in (0, {n}] (got {m})")

    def subproof(m: int, d: list[bytes], b: bool) -> list[bytes]:
        n = len(d)
        if m == n:
            return [] if b else [root_from_hashes(d)]
        k = _split(n)
        if m <= k:
            return subproof(m, d[:k], b) + [root_from_hashes(d[k:])]
        return subproof(m - k, d[k:], False) + [root_from_hashes(d[:k])]

    return subproof(m, hashes, True)


def verify_inclusion(leaf: bytes, index: int, size: int, path: list[bytes], root: bytes) -> bool:
    """RFC 9162 2.1.3.2, for a leaf hash."""
    if index >= size or index < 0:
        return False
    fn, sn = index, size - 1
    r = leaf
    for p in path:
        if sn == 0:
            return False
        if fn & 1 or fn == sn:
            r = node_hash(p, r)
            if not fn & 1:
                while fn and not fn & 1:
                    fn >>= 1
                    sn >>= 1
        else:
            r = node_hash(r, p)
        fn >>= 1
        sn >>= 1
    return sn == 0 and r == root


def verify_consistency(size1: int, size2: int, root1: bytes, root2: bytes, proof: list[bytes]) -> bool:
    """RFC 9162 2.1.4.2."""
    if size1 > size2 or size1 <= 0:
        return False
    if size1 == size2:
        return not proof and root1 == root2
    if not proof:
        return False
    path = list(proof)
    if size1 & (size1 - 1) == 0:  # a power of two: prepend first_hash
        path = [root1] + path
    fn, sn = size1 - 1, size2 - 1
    while fn & 1:
        fn >>= 1
        sn >>= 1
    fr = sr = path[0]
    for c in path[1:]:
        if sn == 0:
            return False
        if fn & 1 or fn == sn:
            fr = node_hash(c, fr)
            sr = node_hash(c, sr)
            if not fn & 1:
                while fn and not fn & 1:
                    fn >>= 1
                    sn >>= 1
        else:
            sr = node_hash(sr, c)
        fn >>= 1
        sn >>= 1
    return sn == 0 and fr == root1 and sr == root2
