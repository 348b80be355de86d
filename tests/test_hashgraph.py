"""Hashgraph consensus: randomized multi-peer gossip with message loss must give every
peer the same total order (one a prefix of the other), and forks are detected."""

import random

import pytest
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
from cryptography.hazmat.primitives.serialization import Encoding, PublicFormat

from hfgat.ledger_wire import make_event
from ledger.hashgraph import Hashgraph, HashgraphError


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


def assert_one_order(orders, n):
    """Consensus made progress, and every peer's order is a prefix of every other's."""
    assert max(len(o) for o in orders) > n, "consensus made progress"
    for a in orders:
        for b in orders:
            k = min(len(a), len(b))
            assert a[:k] == b[:k]


@pytest.mark.parametrize("seed", range(50))
def test_random_gossip_with_loss_gives_every_peer_the_same_order(seed):
    n = 4 + seed % 4
    peers = simulate(n, 40 * n, seed)
    assert_one_order([p.order for p in peers], n)


def test_a_fork_is_detected_and_seen_by_ancestry_alone():
    keys, pubs = members(4)
    g = Hashgraph(pubs)
    roots = [make_event(keys[i], i, 0, b"", b"", 0) for i in range(4)]
    for e in roots:
        g.insert(e)
    a = make_event(keys[3], 3, 1, roots[3].hash, roots[0].hash, 1, (b"pay alice",))
    b = make_event(keys[3], 3, 1, roots[3].hash, roots[1].hash, 1, (b"pay bob",))
    g.insert(a)
    g.insert(b)                                            # kept: honest events may build on it
    assert g.forkers == {3} and g.twins[(3, 1)] == [a.hash, b.hash]
    x = make_event(keys[0], 0, 1, roots[0].hash, a.hash, 2)  # holds one twin
    y = make_event(keys[1], 1, 1, roots[1].hash, b.hash, 2)  # holds the other
    g.insert(x)
    g.insert(y)
    z = make_event(keys[0], 0, 2, x.hash, y.hash, 3)          # holds both: a fork below it
    g.insert(z)
    assert g.sees(x.hash, a.hash) and g.sees(x.hash, roots[3].hash) and not g.is_ancestor(b.hash, x.hash)
    assert g.is_ancestor(a.hash, z.hash) and g.is_ancestor(b.hash, z.hash)
    assert not g.sees(z.hash, a.hash) and not g.sees(z.hash, roots[3].hash)   # nothing of the forker
    assert g.sees(z.hash, roots[1].hash) and g.sees(z.hash, y.hash)


def _fork_simulation(n, steps, seed, loss=0.2):
    """Random gossip in which member n-1 forks: at every 5th event it signs two events
    on one self-parent and hands each to different peers."""
    rng = random.Random(seed)
    keys, pubs = members(n)
    peers = [Hashgraph(pubs) for _ in range(n)]
    known = [[] for _ in range(n)]
    bad = n - 1
    for i in range(n):
        e = make_event(keys[i], i, 0, b"", b"", 0, (f"tx {i}.0".encode(),))
        peers[i].insert(e)
        known[i].append(e)
    seqs = [0] * n
    branch = [peers[bad].heads[bad], peers[bad].heads[bad]]

    def give(i, events):
        for e in events:
            if not peers[i].has(e.hash):
                try:
                    peers[i].insert(e)
                except HashgraphError:
                    continue
                known[i].append(e)

    for step in range(1, steps):
        i, j = rng.sample(range(n), 2)
        if rng.random() < loss:
            continue
        give(i, known[j])
        if i == bad:
            seqs[i] += 1
            if seqs[i] % 5 == 0:
                twins = [make_event(keys[i], i, seqs[i], branch[k], peers[i].heads[j], step, (f"twin {k}".encode(),))
                         for k in (0, 1)]
                give(i, twins[:1])
                give(j, known[i] + twins[1:])   # the victim gets the other twin (with its history)
                branch = [twins[0].hash, twins[0].hash]
                continue
            e = make_event(keys[i], i, seqs[i], branch[0], peers[i].heads[j], step)
            give(i, [e])
            branch = [e.hash, e.hash]
            continue
        seqs[i] += 1
        e = make_event(keys[i], i, seqs[i], peers[i].heads[i], peers[j].heads[j], step, (f"tx {i}.{seqs[i]}".encode(),))
        give(i, [e])
    return peers


@pytest.mark.parametrize("seed", range(12))
def test_a_forking_member_is_detected_and_cannot_split_the_honest_order(seed):
    n = 4 + seed % 4
    peers = _fork_simulation(n, 45 * n, seed)
    honest = peers[:-1]
    assert all(n - 1 in p.forkers for p in honest), "every honest peer saw the fork"
    assert_one_order([p.order for p in honest], n)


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


def test_four_members_in_a_gossip_ring_match_the_hand_computed_consensus():
    """A hand-worked 4-member example (A, B, C, D; supermajority 3). After the initial
    events a0..d0 (timestamps 1..4), B syncs from A, C from B, D from C, A from D, and
    so on (timestamps 5, 6, 7, ...). Worked by hand from Baird's definitions:

    - b1, c1, d1 strongly see fewer than 3 round-0 witnesses (c1 only a0; d1 a0 and b0),
      a1 strongly sees a0, b0, c0 (d0 is seen by D and A only): a1 is the first round-1
      witness; b2, c2, d2 are round-1 witnesses; a_k starts round k.
    - every round-1 witness sees every round-0 witness (YES votes); a2 strongly sees
      a1, b2, c2: 3 YES, so every round-0 witness is famous, decided at a2.
    - round received 1 for a0..d0, b1, c1, d1, a1 (the ancestors of all of a1, b2, c2, d2);
      consensus timestamps (lower median of the first self-ancestors of a1, b2, c2, d2
      that reach the event): a0 5; b0, b1 6; c0, c1 7; d0, d1 8; a1 9.
    """
    keys = [Ed25519PrivateKey.from_private_bytes(bytes([i + 1]) * 32) for i in range(4)]
    pubs = [k.public_key().public_bytes(Encoding.Raw, PublicFormat.Raw) for k in keys]
    g = Hashgraph(pubs)
    name = {}
    head = [None] * 4
    seq = [0] * 4
    for i in range(4):
        e = make_event(keys[i], i, 0, b"", b"", i + 1)
        g.insert(e)
        head[i] = e.hash
        name[e.hash] = "abcd"[i] + "0"
    t = 5
    for cycle in range(1, 6):
        for i in (1, 2, 3, 0):                    # B from A, C from B, D from C, A from D
            src = (i - 1) % 4
            seq[i] += 1
            e = make_event(keys[i], i, seq[i], head[i], head[src], t)
            t += 1
            g.insert(e)
            head[i] = e.hash
            name[e.hash] = "abcd"[i] + str(seq[i])
    by = {v: k for k, v in name.items()}
    rnd = {v: g.nodes[k].round for k, v in name.items()}
    assert [rnd["a%d" % k] for k in range(5)] == [0, 1, 2, 3, 4]
    assert [rnd[x] for x in ("b1", "c1", "d1")] == [0, 0, 0]
    assert [rnd[x] for x in ("b2", "c2", "d2", "b3")] == [1, 1, 1, 2]
    assert sorted(name[w] for w in g.witnesses[0]) == ["a0", "b0", "c0", "d0"]
    assert sorted(name[w] for w in g.witnesses[1]) == ["a1", "b2", "c2", "d2"]
    assert all(g.nodes[by[x]].famous for x in ("a0", "b0", "c0", "d0", "a1", "b2", "c2", "d2"))
    assert not g.strongly_sees(by["d1"], by["c0"]) and g.strongly_sees(by["a1"], by["c0"])
    assert not g.strongly_sees(by["a1"], by["d0"])
    first = [name[h] for h in g.order[:8]]
    assert sorted(first) == sorted(["a0", "b0", "c0", "d0", "b1", "c1", "d1", "a1"])
    assert all(g.nodes[by[x]].round_received == 1 for x in first)
    ts = {x: g.nodes[by[x]].consensus_ts for x in first}
    assert ts == {"a0": 5, "b0": 6, "b1": 6, "c0": 7, "c1": 7, "d0": 8, "d1": 8, "a1": 9}
    assert first[0] == "a0" and first[-1] == "a1"
    assert [ts[x] for x in first] == sorted(ts.values())


# The hashgraph of Baird's "Hashgraph consensus: detailed examples" (SWIRLDS-TR-2016-02),
# read off its figure: each event as (name, other parent), the creator's previous event
# being the self-parent; a, b, c, d are the first events. A name's digit is the round the
# report's figure gives it (1 = the first events' round); a name without "_k" is a witness.
REPORT_EVENTS = [
    ("d1_1", "b"), ("b1_1", "d1_1"), ("d1_2", "b1_1"), ("b1_2", "c"), ("a1_1", "b1_1"), ("d1_3", "b1_2"),
    ("c1_1", "b1_2"), ("b1_3", "d1_3"),
    ("d2", "a1_1"), ("a2", "d2"), ("b2", "d2"), ("a2_1", "c1_1"), ("c2", "a2_1"), ("d2_1", "b2"), ("a2_2", "b2"),
    ("d2_2", "a2_2"), ("b2_1", "a2_2"),
    ("b3", "d2_2"), ("a3", "b3"), ("d3", "b3"), ("d3_1", "c2"), ("c3", "d3_1"), ("b3_1", "a3"), ("b3_2", "a3"),
    ("a3_1", "b3_2"), ("b3_3", "d3_1"), ("a3_2", "b3_3"), ("b3_4", "a3_2"), ("d3_2", "b3_3"),
    ("d4", "c3"), ("b4", "d4"),
]


def test_the_reports_worked_example_rounds_fame_and_first_order_checked_by_hand():
    """Rounds and witnesses are the report's (its figure). Fame and order worked by hand
    (rounds here count from 0, the report's from 1; supermajority 3 of 4):

    - the report's round-2 witnesses d2, a2, b2, c2 each see all four first events (d2
      through d1_3 and a1_1, a2 and b2 through d2, c2 through a2_1): YES votes, and the
      round-3 witnesses strongly see three of them: a, b, c, d are famous.
    - c2 is an ancestor of only c3 among the round-3 witnesses (d3_1 reaches it, but
      b3, a3, d3 come before d3_1): votes b3 no, a3 no, d3 no, c3 yes, and d4 strongly
      sees b3, a3, d3: c2 is not famous. d2 is seen by all four: famous, as are a2, b2.
    - received in the report's round 2: the events that d2, a2 and b2 all descend from;
      a2 and b2 both have d2 as other-parent, so that is d2 and its ancestors: a, b, c,
      d, d1_1, b1_1, d1_2, b1_2, a1_1, d1_3 and d2 itself (11 events).
    - consensus timestamps (first events at t = 0, then t = 1, 2, ... in the list's
      order): for a, the first self-ancestors of d2, a2, b2 that reach it are d2 (t 9),
      a itself (t 0) and b2 (t 11): median 9; for d2: d2 (9), a2 (10), b2 (11): 10.
    """
    keys = [Ed25519PrivateKey.from_private_bytes(bytes([i + 7]) * 32) for i in range(4)]
    g = Hashgraph([k.public_key().public_bytes(Encoding.Raw, PublicFormat.Raw) for k in keys])
    by, name, head = {}, {}, {}
    for i, c in enumerate("abcd"):
        e = make_event(keys[i], i, 0, b"", b"", 0)
        g.insert(e)
        by[c], name[e.hash], head[c] = e.hash, c, e.hash
    for t, (n, other) in enumerate(REPORT_EVENTS, start=1):
        c = n[0]
        i = "abcd".index(c)
        e = make_event(keys[i], i, g.nodes[head[c]].ev.seq + 1, head[c], by[other], t)
        g.insert(e)
        by[n], name[e.hash], head[c] = e.hash, n, e.hash
    for n, _ in REPORT_EVENTS:
        assert g.nodes[by[n]].round == int(n[1]) - 1, n
        assert g.nodes[by[n]].witness == ("_" not in n), n
    assert [sorted(name[w] for w in g.witnesses[r]) for r in range(4)] == [
        ["a", "b", "c", "d"], ["a2", "b2", "c2", "d2"], ["a3", "b3", "c3", "d3"], ["b4", "d4"]]
    assert all(g.nodes[by[x]].famous is True for x in ("a", "b", "c", "d", "d2", "a2", "b2"))
    assert g.nodes[by["c2"]].famous is False
    assert not g.is_ancestor(by["c2"], by["d3"]) and g.is_ancestor(by["c2"], by["c3"])
    received = [name[h] for h in g.order]
    assert sorted(received) == sorted(["a", "b", "c", "d", "d1_1", "b1_1", "d1_2", "b1_2", "a1_1", "d1_3", "d2"])
    assert all(g.nodes[by[x]].round_received == 1 for x in received)
    assert g.nodes[by["a"]].consensus_ts == 9 and g.nodes[by["d2"]].consensus_ts == 10
    assert [g.nodes[h].consensus_ts for h in g.order] == sorted(g.nodes[h].consensus_ts for h in g.order)


def _by_definition(g, x, ws):
    return [w for w in ws if g.strongly_sees(x, w)]


@pytest.mark.parametrize("seed", range(6))
def test_the_fast_strongly_seeing_matches_the_definition_with_and_without_a_forker(seed):
    """_strongly_seen (rows of ancestry vectors, general path only for forkers' chains)
    agrees with strongly_sees pair by pair, for every event against the witnesses of its
    round and the round before."""
    n = 4 + seed % 4
    graphs = [next(p for p in _fork_simulation(n, 30 * n, seed) if p.forkers), simulate(n, 30 * n, seed)[0]]
    assert graphs[0].forkers and not graphs[1].forkers
    checked = 0
    for g in graphs:
        for x, node in list(g.nodes.items()):
            for r in (node.round - 1, node.round):
                ws = g.witnesses.get(r, [])
                assert g._strongly_seen(x, ws) == _by_definition(g, x, ws)
                checked += len(ws)
    assert checked > 100


@pytest.mark.parametrize("seed,fork", [(s, f) for s in range(4) for f in (False, True)])
def test_round_received_times_match_a_walk_along_each_famous_witness_chain(seed, fork):
    """Galloping and bisection along by_creator (members that never forked) and the walk
    back along a forker's own chain both give what a walk along each famous witness's
    chain gives, for the events received in a round and the next (these are not below
    every famous witness of it: None) and for events received up to four rounds earlier
    (their answer lies far below the witness: the gallop takes many steps)."""
    n = 4 + seed % 4
    if fork:
        g = next(p for p in _fork_simulation(n, 40 * n, seed) if p.forkers)
    else:
        g = simulate(n, 40 * n, seed)[0]
    assert bool(g.forkers) == fork and g.order
    compared = forker_walks = 0
    for r in range(g._decided_upto + 1):
        famous = [w for w in g.witnesses[r] if g.nodes[w].famous]
        for h in [h for h in g.order if r - 4 <= g.nodes[h].round_received <= r + 1][-80:]:
            got = g._received_times(h, famous)
            want = []
            for w in famous:
                chain = [w]
                while g.nodes[chain[-1]].ev.self_parent:
                    chain.append(g.nodes[chain[-1]].ev.self_parent)
                below = [e for e in reversed(chain) if g.is_ancestor(h, e)]
                want.append(g.nodes[below[0]].ev.timestamp if below else None)
                if below and g.nodes[w].ev.creator in g.forkers and below[0] != w:
                    forker_walks += 1
            if None in want:
                assert got is None
            else:
                assert got == want
                compared += 1
    assert compared > 20
    assert forker_walks > 0 if fork else forker_walks == 0
