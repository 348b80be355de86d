"""The Kademlia DHT over the network: nodes on their own Zenoh sessions through a real
router process, RPCs as Zenoh queries with millisecond timeouts."""

import dataclasses
import hashlib
import math
import subprocess
import sys

import msgpack
import pytest
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from conftest import ROOT
from hfgat.dht_wire import Call, Reply
from hfgat.keys import Keys
from ledger.dht import DHTError, DHTNode, DHTParams, id_hex
from hfgat.records import sign

N = 14
PARAMS = DHTParams(k=5, alpha=3, rpc_timeout_ms=300, read_quorum=3)


def _key(i: int) -> Ed25519PrivateKey:
    return Ed25519PrivateKey.from_private_bytes(hashlib.sha256(b"dht-test-node-%d" % i).digest())


@pytest.fixture(scope="module")
def router():
    from hfgat.zconf import free_port, tcp_endpoint, wait_port

    port = free_port()
    ep = tcp_endpoint("127.0.0.1", port)
    p = subprocess.Popen([sys.executable, "-m", "hfgat.router", "--listen", ep, "--run", "dhttest"], cwd=ROOT,
                         start_new_session=True)
    try:
        wait_port("127.0.0.1", port, 20)
        yield ep
    finally:
        p.terminate()
        p.wait(10)


@pytest.fixture
def swarm(router):
    import zenoh

    from hfgat.zconf import client_config

    sessions = [zenoh.open(client_config([router])) for _ in range(N)]
    nodes = [DHTNode(s, Keys("dhttest"), _key(i), PARAMS) for i, s in enumerate(sessions)]
    for nd in nodes[1:]:
        assert nd.bootstrap([nodes[0].id], retry_s=5.0) == 1
    try:
        yield nodes
    finally:
        for nd in nodes:
            try:
                nd.close()
            except Exception:
                pass
        for s in sessions:
            s.close()


def _holders(nodes, key):
    return [nd for nd in nodes if key in nd.store]


def test_put_then_get_from_every_node_in_few_rounds(swarm):
    rec = sign(Ed25519PrivateKey.generate(), b"proof bytes", 1, b"event-1")
    assert swarm[3].put(rec) == PARAMS.k
    assert len(_holders(swarm, rec.key)) == PARAMS.k
    for nd in swarm:
        nd.lookup_rounds.clear()
        assert nd.get(rec.key) == rec
        assert max(nd.lookup_rounds) <= math.ceil(math.log2(N))


def test_lookup_finds_the_true_k_closest(swarm):
    ids = [nd.id for nd in swarm]
    for seed in range(5):
        target = int.from_bytes(hashlib.sha256(b"target %d" % seed).digest(), "big")
        start = swarm[seed]
        got, _ = start.lookup(target)
        truth = sorted((i for i in ids if i != start.id), key=lambda i: i ^ target)[:PARAMS.k]
        assert got == truth


def test_bad_signature_stale_seq_and_failed_cas_are_rejected_on_put(swarm):
    owner = Ed25519PrivateKey.generate()
    rec = sign(owner, b"v1", 5, b"k")
    assert swarm[1].put(rec) == PARAMS.k
    forged = dataclasses.replace(rec, value=b"v2", seq=6)  # the old signature does not cover it
    with pytest.raises(Exception, match="bad signature"):
        swarm[2].put(forged)
    # a valid record with a stale sequence number is refused by every replica
    before = sum(nd.stats["puts_rejected"] for nd in swarm)
    assert swarm[2].put(sign(owner, b"older", 4, b"k")) == 0
    assert sum(nd.stats["puts_rejected"] for nd in swarm) - before == PARAMS.k
    # compare-and-swap names the sequence number it replaces
    assert swarm[2].put(sign(owner, b"v3", 7, b"k"), cas=3) == 0
    assert swarm[2].put(sign(owner, b"v3", 7, b"k"), cas=5) == PARAMS.k
    assert swarm[9].get(rec.key).value == b"v3"


def test_a_network_that_grew_past_k_is_not_taken_for_a_small_one(swarm):
    """A node that joined when the network had fewer than k nodes saw all of it then; once
    more nodes join, a store must go to the k replicas alone, never to every node (a
    snapshot of the small network that outlived its growth once sent a put to all 13)."""
    early = swarm[2]                        # it joined when nodes 0 and 1 were all there was
    ids = [nd.id for nd in swarm]
    others = [ids[0], ids[1]] + [i for i in ids[3:]][:PARAMS.k - 3]
    assert not early._whole_network(others)
    for i, nd in enumerate(swarm):
        rec = sign(Ed25519PrivateKey.generate(), b"v", 1, b"grown-%d" % i)
        assert nd.put(rec) == PARAMS.k
        assert len(_holders(swarm, rec.key)) == PARAMS.k
    assert sum(nd.stats["stores_to_all"] for nd in swarm) == 0


def test_a_forged_value_is_rejected_on_get_and_the_stale_replica_repaired(swarm):
    rec = sign(Ed25519PrivateKey.generate(), b"true value", 1, b"x")
    swarm[0].put(rec)
    holders = _holders(swarm, rec.key)
    t = int.from_bytes(rec.key, "big")
    liar, lagging = sorted(holders, key=lambda nd: nd.id ^ t)[:2]   # both among the read quorum
    liar.store[rec.key] = dataclasses.replace(rec, value=b"forged value")   # a node that lies
    del lagging.store[rec.key]                                              # a replica that lost it
    reader = next(nd for nd in swarm if nd not in holders)
    got = reader.get(rec.key)
    assert got == rec
    assert reader.stats["gets_rejected"] >= 1
    assert reader.stats["read_repairs"] >= 1
    assert lagging.store.get(rec.key) == rec


def test_a_silent_node_times_out_and_the_read_still_succeeds(swarm):
    rec = sign(Ed25519PrivateKey.generate(), b"v", 1, b"t")
    swarm[0].put(rec)
    holders = _holders(swarm, rec.key)
    t = int.from_bytes(rec.key, "big")
    gone = sorted(holders, key=lambda nd: nd.id ^ t)[:2]   # the closest replicas: asked first
    for nd in gone:
        nd.close()   # stop answering: their RPCs time out
    reader = next(nd for nd in swarm if nd not in holders)
    assert reader.get(rec.key) == rec
    assert reader.stats["rpc_timeouts"] >= 1
    known = reader.table.closest(t, 50)
    assert not [nd for nd in gone if nd.id in known]


def test_quorum_not_reached_is_an_error(swarm):
    rec = sign(Ed25519PrivateKey.generate(), b"v", 1, b"q")
    swarm[0].put(rec)
    reader = swarm[-1]
    for nd in swarm:
        if nd is not reader:
            nd.close()
    with pytest.raises(DHTError, match="quorum not reached|no node"):
        reader.get(rec.key)


def test_republish_restores_the_replicas(swarm):
    rec = sign(Ed25519PrivateKey.generate(), b"v", 1, b"r")
    swarm[4].put(rec)
    holders = _holders(swarm, rec.key)
    keep = holders[0]
    for nd in holders[1:]:
        del nd.store[rec.key]
    assert keep.republish(force=True) == 1
    assert len(_holders(swarm, rec.key)) == PARAMS.k


def test_forged_and_malformed_requests_are_dropped_and_counted(swarm, router):
    import zenoh

    from hfgat.zconf import client_config

    target = swarm[2]
    body = msgpack.packb({"op": "ping"})
    other = Ed25519PrivateKey.generate()
    bad_sig = msgpack.packb({"body": body, "pub": swarm[5].pub, "sig": other.sign(b"hfgat-dht-rpc/1|" + body)})
    with zenoh.open(client_config([router])) as s:
        for payload in (bad_sig, b"\xc1 not msgpack", msgpack.packb({"body": 3})):
            assert list(s.get(Keys("dhttest").dht(id_hex(target.id)), payload=payload, timeout=0.3)) == []
    assert target.stats["forged"] == 1
    assert target.stats["malformed"] == 2
    assert target.rpc_many([swarm[7].id], Call("ping"))[swarm[7].id] == Reply(True)


def test_in_a_network_smaller_than_k_a_put_reaches_every_node_without_a_lookup(router):
    """With 4 nodes and k = 5 every node is among any key's k closest: once a lookup has
    found the whole network smaller than k, puts go to the table's live nodes directly,
    in one query to every node's key; with the window set to 0 every put looks up, and both reach the same replicas."""
    import zenoh

    from hfgat.zconf import client_config

    sessions = [zenoh.open(client_config([router])) for _ in range(4)]
    try:
        for window in (10.0, 0.0):
            params = dataclasses.replace(PARAMS, small_network_s=window)
            nodes = [DHTNode(s, Keys(f"dhtsmall{int(window)}"), _key(100 + i), params) for i, s in enumerate(sessions)]
            for nd in nodes[1:]:
                assert nd.bootstrap([nodes[0].id], retry_s=5.0) == 1
            writer = nodes[1]
            writer.lookup(writer.id)                     # a complete lookup: 3 others, fewer than k
            before = len(writer.lookup_rounds)
            for j in range(3):
                assert writer.put(sign(_key(200 + j), b"v%d" % j, 1)) == 4
            looked_up = len(writer.lookup_rounds) - before
            if window:   # the replicas are the whole network: one query to all of them
                assert writer.stats["puts_without_lookup"] == 3 and looked_up == 0
                assert writer.stats["stores_to_all"] == 3 and writer.stats["rpc_timeouts"] == 0
            else:
                assert writer.stats["puts_without_lookup"] == 0 and looked_up == 3
                assert writer.stats["stores_to_all"] == 0
            assert all(len(nd.store) == 3 for nd in nodes)
            for nd in nodes:
                nd.close()
    finally:
        for s in sessions:
            s.close()


def test_put_many_stores_each_record_on_its_own_k_closest_with_one_rpc_per_node(swarm):
    """A batch of records with different keys (so different replica sets among 14 nodes
    with k = 5): each lands on exactly its k closest, readable from anywhere, and each
    node gets one request for all the records it keeps; a stale record in a batch is
    refused on its own while the others are stored."""
    owner = Ed25519PrivateKey.generate()
    recs = [sign(owner, b"audit record %d" % i, 1, b"batch-%d" % i) for i in range(9)]
    writer = swarm[5]
    calls = []
    real = writer.rpc_many

    def spy(nodes, msg):
        calls.append((tuple(nodes), msg.op))
        return real(nodes, msg)

    writer.rpc_many = spy
    counts = writer.put_many(recs)
    assert counts == [PARAMS.k] * len(recs)
    # before any read (a read may leave a copy on a node its lookup met: read-repair)
    stored_at = [n for nodes, op in calls if op == "store_many" for n in nodes]
    assert not [c for c in calls if c[1] == "store"]
    holders = {nd.id for rec in recs for nd in _holders(swarm, rec.key)} - {writer.id}
    assert sorted(stored_at) == sorted(holders)            # one request per node
    for rec in recs:
        t = int.from_bytes(rec.key, "big")
        true_closest = sorted((nd.id for nd in swarm), key=lambda n: n ^ t)[:PARAMS.k]
        assert sorted(nd.id for nd in _holders(swarm, rec.key)) == sorted(true_closest)
    for rec in recs:
        assert swarm[11].get(rec.key) == rec
    # a stale copy among fresh ones: refused alone
    newer = [sign(owner, b"audit record %d v2" % i, 2, b"batch-%d" % i) for i in range(3)]
    assert writer.put_many([newer[0]]) == [PARAMS.k]
    counts = writer.put_many([recs[0], newer[1], newer[2]])
    assert counts == [0, PARAMS.k, PARAMS.k]
    assert swarm[2].get(newer[0].key) == newer[0] and swarm[2].get(newer[1].key) == newer[1]


def _signed_request(key, msg):
    """An RPC as any process could send it: its own key signs the envelope (a node takes
    every caller's key: the id is derived from it)."""
    from hfgat.dht_wire import REQ_TAG
    from hfgat.identity import public_bytes

    body = msgpack.packb(msg)
    return msgpack.packb({"body": body, "pub": public_bytes(key), "sig": key.sign(REQ_TAG + body)})


def _ask(session, node, key, msg, timeout=5.0):
    """One RPC straight to ``node``'s key; its decoded replies."""
    got = session.get(Keys("dhttest").dht(id_hex(node.id)), payload=_signed_request(key, msg), timeout=timeout)
    return [msgpack.unpackb(r.ok.payload.to_bytes(), raw=False) for r in got if r.ok is not None]


def test_a_forged_record_sent_straight_to_a_replica_is_refused_counted_and_not_stored(swarm, router):
    """Issue 18, item 24: a writer checks its own record before it puts it (the test
    above), so no replica ever saw a forged one there. Here a Byzantine caller sends store
    and store_many RPCs straight to a replica's key: a record whose signature does not
    cover its value, one that would replace a stored record, and a stale copy are refused
    (counted: records_forged for the forgeries, puts_rejected for all) and not stored,
    while the honest record beside them in a batch is; a record whose seq does not fit its
    8 signed bytes is malformed: dropped without a reply and counted."""
    import zenoh

    from hfgat.zconf import client_config
    from hfgat.dht_wire import record_to_wire

    caller, owner = Ed25519PrivateKey.generate(), Ed25519PrivateKey.generate()
    true = sign(owner, b"true value", 3, b"direct")
    assert swarm[1].put(true) == PARAMS.k
    replica = next(nd for nd in _holders(swarm, true.key) if nd is not swarm[1])
    fresh = sign(owner, b"fresh value", 1, b"other")
    forged_new = dataclasses.replace(sign(owner, b"v", 1, b"forged-new"), value=b"not what was signed")
    forged_over = dataclasses.replace(true, value=b"forged value", seq=9)        # would replace the true one
    before = dict(replica.stats)
    with zenoh.open(client_config([router])) as s:
        rep = _ask(s, replica, caller, {"op": "store", "target": forged_new.key, "record": record_to_wire(forged_new)})
        assert rep == [{"ok": False, "error": "bad signature"}]
        rep = _ask(s, replica, caller, {"op": "store_many", "items": [
            [forged_over.key, record_to_wire(forged_over), None], [fresh.key, record_to_wire(fresh), None],
            [true.key, record_to_wire(sign(owner, b"older", 2, b"direct")), None]]})
        assert [[r["ok"] for r in x["results"]] for x in rep] == [[False, True, False]]
        huge = record_to_wire(true)
        huge[2] = 2 ** 64 - 1
        assert _ask(s, replica, caller, {"op": "store", "target": true.key, "record": huge}) == []
    assert forged_new.key not in replica.store and replica.store[true.key] == true
    assert replica.store[fresh.key] == fresh
    d = {k: replica.stats[k] - before.get(k, 0) for k in ("records_forged", "puts_rejected", "malformed",
                                                          "callback_errors")}
    assert d == {"records_forged": 2, "puts_rejected": 3, "malformed": 1, "callback_errors": 0}, d
    assert swarm[9].get(true.key) == true


def test_a_byzantine_nodes_malformed_replies_count_as_no_answer(swarm, router):
    """A node on the bus that answers RPCs with replies of the wrong shape (node ids that
    are not a list of 32-byte ids, a reply that is not a map, huge numbers): the caller
    counts each as malformed and as no answer, and its lookups and reads go on."""
    import itertools

    import zenoh

    from hfgat.zconf import client_config
    from ledger.kademlia import node_id
    from hfgat.identity import public_bytes

    liar_key = Ed25519PrivateKey.generate()
    liar = node_id(public_bytes(liar_key))
    junk = itertools.cycle([msgpack.packb({"ok": True, "nodes": 7}), msgpack.packb([1, 2]),
                            msgpack.packb({"ok": 2 ** 64 - 1}), msgpack.packb({"ok": True, "nodes": [b"x" * 5]}),
                            b"\xc1", msgpack.packb({"ok": True, "results": [1]})])
    with zenoh.open(client_config([router])) as s:
        q = s.declare_queryable(Keys("dhttest").dht(id_hex(liar)), lambda query: query.reply(query.key_expr, next(junk)))
        try:
            reader = swarm[6]
            rec = sign(Ed25519PrivateKey.generate(), b"v", 1, b"liar")
            assert swarm[0].put(rec) == PARAMS.k
            before = reader.stats["malformed"]
            for _ in range(6):
                assert reader.rpc_many([liar], Call("ping")) == {liar: None}
                reader.table.seen(liar, 0.0)
            assert reader.stats["malformed"] - before == 6 and reader.stats["malformed_replies"] >= 6
            reader.table.seen(liar, 0.0)
            assert liar not in reader.lookup(int.from_bytes(rec.key, "big"))[0]
            assert reader.get(rec.key) == rec
        finally:
            q.undeclare()


def test_a_flood_of_valid_records_under_new_keys_is_refused_past_the_nodes_byte_budget(router):
    """Anyone may store a record under their own key: without a bound, a flood of valid
    records (64 kB each at most) grew a node's memory without end. Past
    ``max_stored_bytes`` a record under a new key is refused and counted (store_full);
    a newer record under a key the node holds still replaces it."""
    import zenoh

    from hfgat.zconf import client_config
    from hfgat.dht_wire import record_to_wire

    with zenoh.open(client_config([router])) as s, zenoh.open(client_config([router])) as s2:
        node = DHTNode(s, Keys("dhttest"), _key(300), dataclasses.replace(PARAMS, max_stored_bytes=20_000))
        try:
            flooder = Ed25519PrivateKey.generate()
            recs = [sign(flooder, b"v" * 1000, 1, b"flood-%d" % i) for i in range(40)]
            for r in recs:
                _ask(s2, node, flooder, {"op": "store", "target": r.key, "record": record_to_wire(r)}, timeout=5.0)
            held = sum(r.key in node.store for r in recs)
            assert 10 <= held < 20 and node.stats["store_full"] == 40 - held and node.stored_bytes <= 20_000
            assert recs[0].key in node.store        # taken first, while there was room
            newer = sign(flooder, b"w" * 1000, 2, b"flood-0")
            _ask(s2, node, flooder, {"op": "store", "target": newer.key, "record": record_to_wire(newer)}, timeout=5.0)
            assert node.store[newer.key] == newer and node.stored_bytes <= 20_000
        finally:
            node.close()
