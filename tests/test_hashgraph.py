"""Hashgraph consensus: randomized multi-peer gossip with message loss must give every
peer the same total order (one a prefix of the other), and forks are detected."""

import random

import pytest
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
from cryptography.hazmat.primitives.serialization import Encoding, PublicFormat

from ledger.hashgraph import Hashgraph, HashgraphError, make_event


def members(n):
    keys = [Ed25519PrivateKey.generate() for _ in range(n)]
    pubs = [k.public_key().public_bytes(Encoding.Raw, PublicFormat.Raw) for k in keys]
    return keys, pubs


def simulate(n, steps, seed, loss=0.2):
    rng = random.Random(seed)
    keys, pubs = members(n)
    peers = [Hashgraph(pubs) for _ in range(n)]
    known = [[] for _ in range(n)]           # events each peer holds, in insertion order
    for i in range(n):
        e = make_event(keys[i], i, 0, b"", b"", 0, (f"tx {i}.0".encode(),))
        peers[i].insert(e)
        known[i].append(e)
    seqs = [0] * n
    for step in range(1, steps):
        i, j = rng.sample(range(n), 2)
        if rng.random() < loss:
            continue                             # the sync message was lost
        for e in known[j]:                       # j's events in topological order
            if not peers[i].has(e.hash):
                peers[i].insert(e)
                known[i].append(e)
        seqs[i] += 1
        e = make_event(keys[i], i, seqs[i], peers[i].heads[i], peers[j].heads[j], step,
                       (f"tx {i}.{seqs[i]}".encode(),))
        peers[i].insert(e)
        known[i].append(e)
    return peers


@pytest.mark.parametrize("seed", range(50))
def test_random_gossip_with_loss_gives_every_peer_the_same_order(seed):
    n = 4 + seed % 4
    peers = simulate(n, 40 * n, seed)
    orders = [p.order for p in peers]
    assert max(len(o) for o in orders) > n, "consensus made progress"
    for a in orders:
        for b in orders:
            k = min(len(a), len(b))
            assert a[:k] == b[:k]


def test_a_fork_is_detected_and_the_forker_excluded():
    keys, pubs = members(4)
    g = Hashgraph(pubs)
    roots = [make_event(keys[i], i, 0, b"", b"", 0) for i in range(4)]
    for e in roots:
        g.insert(e)
    a = make_event(keys[3], 3, 1, roots[3].hash, roots[0].hash, 1, (b"pay alice",))
    b = make_event(keys[3], 3, 1, roots[3].hash, roots[1].hash, 1, (b"pay bob",))
    g.insert(a)
    with pytest.raises(HashgraphError, match="fork"):
        g.insert(b)
    assert 3 in g.forkers
    with pytest.raises(HashgraphError, match="excluded"):
        g.insert(make_event(keys[3], 3, 2, a.hash, roots[2].hash, 2))
    assert g.is_ancestor(roots[3].hash, a.hash)
    assert not g.sees(a.hash, roots[3].hash)                  # nothing of a forker is seen any more
    assert g.sees(a.hash, roots[0].hash)


def test_bad_signature_and_unknown_parent_are_refused():
    keys, pubs = members(4)
    g = Hashgraph(pubs)
    e = make_event(keys[0], 0, 0, b"", b"", 0)
    forged = make_event(keys[1], 0, 0, b"", b"", 0)       # signed by the wrong member
    with pytest.raises(HashgraphError, match="signature"):
        g.insert(forged)
    g.insert(e)
    with pytest.raises(HashgraphError, match="unknown parent"):
        g.insert(make_event(keys[0], 0, 1, e.hash, b"\x01" * 32, 1))
