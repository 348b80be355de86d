import math
import random

import pytest

from ledger.kademlia import RoutingTable, distance, iterative_find, node_id


def network(n, seed, k=20):
    rng = random.Random(seed)
    ids = [node_id(rng.randbytes(32)) for _ in range(n)]
    tables = {i: RoutingTable(i, k) for i in ids}
    # each node joins through a bootstrap node and learns some peers (as a join lookup would)
    for i in ids:
        for j in rng.sample(ids, min(n, 40)):
            tables[i].seen(j)
    return ids, tables


def test_node_ids_are_bound_to_keys_and_distance_is_xor():
    a, b = node_id(b"\x01" * 32), node_id(b"\x02" * 32)
    assert a != b and node_id(b"\x01" * 32) == a
    assert distance(a, b) == a ^ b and distance(a, a) == 0


def test_buckets_keep_live_old_nodes_and_evict_dead_ones():
    t = RoutingTable(0, k=2)
    # three nodes in the same bucket (the top bit set)
    x, y, z = 1 << 255, (1 << 255) | 1, (1 << 255) | 2
    assert t.seen(x) and t.seen(y)
    assert not t.seen(z, alive=lambda n: True)        # the oldest answers: the newcomer waits
    # x answered the ping, so it became the most recent; y is now the oldest
    assert t.seen(z, alive=lambda n: False)           # the oldest is dead: replaced
    assert set(t.buckets[255]) == {x, z}


@pytest.mark.parametrize("seed", range(5))
def test_lookup_returns_the_true_k_closest_within_log2_n_rounds(seed):
    n = 64
    ids, tables = network(n, seed)
    rng = random.Random(seed + 100)

    def find_node(peer, target):
        return tables[peer].closest(target, 20)

    for _ in range(10):
        target = rng.getrandbits(256)
        start = rng.choice(ids)
        got, rounds = iterative_find(tables[start], target, find_node)
        truth = sorted((i for i in ids if i != start), key=lambda i: i ^ target)[:20]
        assert got == truth
        assert rounds <= math.ceil(math.log2(n))


def test_silent_peers_are_dropped_and_the_lookup_still_finds_the_live_closest():
    ids, tables = network(64, 9)
    dead = set(ids[:10])

    def find_node(peer, target):
        return None if peer in dead else tables[peer].closest(target, 20)

    target = 12345
    start = ids[-1]
    got, _ = iterative_find(tables[start], target, find_node)
    truth = sorted((i for i in ids if i not in dead and i != start), key=lambda i: i ^ target)[:20]
    assert got == truth
    assert not dead & set(n for b in tables[start].buckets for n in b if n in got)
