"""RFC 9162 Merkle log against the Certificate Transparency test vectors and the RFC's
verification algorithms."""

import pytest

from ledger.merkle import (consistency_proof, inclusion_path, leaf_hash, mth, verify_consistency,
                           verify_inclusion)

# the leaf inputs and tree heads of the CT reference tests (RFC 6962 / 9162 hashing)
LEAVES = [bytes.fromhex(x) for x in ["", "00", "10", "2021", "3031", "40414243", "5051525354555657",
                                     "606162636465666768696a6b6c6d6e6f"]]
ROOTS = [
    "6e340b9cffb37a989ca544e6bb780a2c78901d3fb33738768511a30617afa01d",
    "fac54203e7cc696cf0dfcb42c92a1d9dbaf70ad9e621f4bd8d98662f00e3c125",
    "aeb6bcfe274b70a14fb067a5e5578264db0fa9b51af5e0ba159158f329e06e77",
    "d37ee418976dd95753c1c73862b9398fa2a2cf9b4ff0fdfe8b30cd95209614b7",
    "4e3bbb1f7b478dcfe71fb631631519a3bca12c9aefca1612bfce4c13a86264d4",
    "76e67dadbcdf1e10e1b74ddc608abd2f98dfb16fbce75277b5232a127f2087ef",
    "ddb89be403809e325750d3d263cd78929c2942b7942a34b77e122c9594a74c8c",
    "5dc9da79a70659a9ad559cb701ded9a2ab9d823aad2f4960cfe370eff4604328",
]


def test_tree_heads_match_the_reference_vectors():
    assert mth([]).hex() == "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
    for n, root in enumerate(ROOTS, start=1):
        assert mth(LEAVES[:n]).hex() == root


def test_inclusion_and_consistency_proofs_match_the_reference_vectors():
    hashes = [leaf_hash(d) for d in LEAVES]
    assert [p.hex() for p in inclusion_path(0, hashes)] == [
        "96a296d224f285c67bee93c30f8a309157f0daa35dc5b87e410b78630a09cfc7",
        "5f083f0a1a33ca076a95279832580db3e0ef4584bdff1f54c8a360f50de3031e",
        "6b47aaf29ee3c2af9af889bc1fb9254dabd31177f16232dd6aab035ca39bf6e4"]
    assert [p.hex()[:16] for p in inclusion_path(5, hashes)] == ["bc1a0643b12e4d2d", "ca854ea128ed050b", "d37ee418976dd957"]
    assert [p.hex()[:16] for p in consistency_proof(6, hashes)] == ["0ebc5d3437fbe2db", "ca854ea128ed050b", "d37ee418976dd957"]
    assert consistency_proof(8, hashes) == []


@pytest.mark.parametrize("n", range(1, 34))
def test_every_inclusion_proof_verifies_and_a_tampered_one_does_not(n):
    data = [f"event-{i}".encode() for i in range(n)]
    hashes = [leaf_hash(d) for d in data]
    root = mth(data)
    for m in range(n):
        path = inclusion_path(m, hashes)
        assert verify_inclusion(hashes[m], m, n, path, root)
        assert not verify_inclusion(leaf_hash(b"forged"), m, n, path, root)
        if path:
            bad = list(path)
            bad[0] = bytes(32)
            assert not verify_inclusion(hashes[m], m, n, bad, root)


@pytest.mark.parametrize("n", range(1, 26))
def test_every_consistency_proof_verifies_and_a_forked_history_does_not(n):
    data = [f"event-{i}".encode() for i in range(n)]
    hashes = [leaf_hash(d) for d in data]
    for m in range(1, n + 1):
        proof = consistency_proof(m, hashes)
        assert verify_consistency(m, n, mth(data[:m]), mth(data), proof)
        forked = data[:m - 1] + [b"rewritten"]
        if m < n:
            assert not verify_consistency(m, n, mth(forked), mth(data), proof)
