"""Fuzzing the ledger's receive paths (issue 18): schema-valid but extreme values, wrong
types and random bytes on every ledger key.

The parsers first, in process and fast (``hfgat.ledger_wire``, the peer's message schemas, the DHT's,
``hfgat.decisions.OrderedQuorum``, audit records read back): each either returns values
inside the schema or raises its one documented error. Then a live run: 4 ledger peer
processes on a real router take a few hundred such messages on ``ledger/events``,
``sync/<i>``, ``submit/<i>``, ``store/<i>``, ``sth/<i>``, ``ordered/<i>`` and the DHT's
keys; no peer dies, every worker still stores proofs, the malformed counts rose, nothing
raised, and region-signed decisions submitted afterwards are ordered identically by all
peers and take effect at a process reading the order as a UAV does."""

import json
import os
import random
import threading
import time

import msgpack
import pytest

from conftest import wait_for
from hfgat.errors import WireError

N = 4
INF, NAN = float("inf"), float("nan")
EXTREMES = [INF, -INF, NAN, 1e300, -1e300, 2 ** 63, 2 ** 64 - 1, -2 ** 63, 2 ** 53, -1, 0, N - 1, N, True, False,
            None, "", "x" * 300, b"", bytes(32), bytes(33), b"\xff" * 5000, [], [0] * 5, [[1, 2]], {}, {"a": 1}, 0.5]
"""values put where any field belongs: some are valid there (0, -1, None, 32 bytes)"""


def _sweep(template: dict) -> list[dict]:
    """Every field of ``template`` replaced by every extreme value, and left out."""
    out = [{k: v for k, v in template.items() if k != f} for f in template]
    return out + [{**template, f: v} for f in template for v in EXTREMES]


def _mutations(template: dict, rng: random.Random, k: int) -> list[dict]:
    """``k`` copies of ``template``, each with one field (sometimes an item of a list
    field, sometimes a missing field) replaced by an extreme value."""
    out = []
    for _ in range(k):
        m = dict(template)
        f = rng.choice(list(m))
        roll = rng.random()
        if roll < 0.1:
            del m[f]
        elif roll < 0.3 and isinstance(m[f], list) and m[f]:
            m[f] = list(m[f])
            m[f][rng.randrange(len(m[f]))] = rng.choice(EXTREMES)
        else:
            m[f] = rng.choice(EXTREMES)
        out.append(m)
    return out


def _event(rng: random.Random) -> list:
    """A wire event of member 1 with one field replaced by an extreme value (half the
    time), else well formed with made-up parents and a signature nobody made."""
    e = [1, rng.randrange(3), os.urandom(32), os.urandom(32), time.time_ns(), [b"tx"], os.urandom(64)]
    if rng.random() < 0.5:
        e[rng.randrange(7)] = rng.choice(EXTREMES)
    return e


def _random_bytes(rng: random.Random, k: int) -> list[bytes]:
    return [bytes(rng.randrange(256) for _ in range(rng.randrange(0, 300))) for _ in range(k)]


def _packed(msgs) -> list[bytes]:
    return [m if isinstance(m, bytes) else msgpack.packb(m) for m in msgs]


RELAY = {"from": 1, "last": [-1] * N, "next": -1, "events": [], "want": 0, "txs": [], "silent": 2}
SYNC = {"from": 1, "last": [-1] * N, "head": None, "events": [], "want": []}
STH = {"t": "req", "log": 1, "peer": 1, "size": 1, "root": bytes(32), "sig": bytes(64), "proofs": [[0, 0, []]]}


def _store_template() -> dict:
    from compliance.entry import critical_event
    from hfgat.identity import uav_key

    return msgpack.unpackb(critical_event(uav_key(7, 0), 0, 1.0, "reflexive", 50.0, 8.0, 400.0, 15.0), raw=False)


def _peer_messages(rng: random.Random, per_kind: int) -> dict[str, list[bytes]]:
    """Per kind of peer key, fuzzed messages: mutated templates, events with extreme
    fields, random bytes."""
    relay = _sweep(RELAY) + _mutations(RELAY, rng, per_kind) + [{**RELAY, "events": [_event(rng)]}
                                                                for _ in range(per_kind)]
    sync = _sweep(SYNC) + _mutations(SYNC, rng, per_kind) + [{**SYNC, "events": [_event(rng) for _ in range(3)]}
                                                             for _ in range(per_kind)]
    sth = _sweep(STH) + _mutations(STH, rng, per_kind) + _mutations({**STH, "t": "nack", "sig": b""}, rng, per_kind)
    store = _sweep(_store_template()) + _mutations(_store_template(), rng, per_kind)
    return {"events": _packed(relay) + _random_bytes(rng, per_kind), "sync": _packed(sync) + _random_bytes(rng, per_kind),
            "sth": _packed(sth) + _random_bytes(rng, per_kind), "store": _packed(store) + _random_bytes(rng, per_kind)}


# ------------------------------------------------------------------- the parsers
def test_the_peers_message_schemas_return_values_in_range_or_raise_wire_error():
    from hfgat.ledger_wire import MAX_INDEX, CriticalEvent, RelayMessage, SyncMessage, TreeHead, decode_event

    rng = random.Random(1)
    msgs = _peer_messages(rng, 300)
    ok = 0
    for raw in msgs["sync"]:
        try:
            sender, last, head, events, want = SyncMessage.parse(raw, N)
        except WireError:
            continue
        ok += 1
        assert 0 <= sender < N and len(last) == N and all(-1 <= x < MAX_INDEX and type(x) is int for x in last)
        assert head is None or len(head) == 32
        assert all(isinstance(h, bytes) and len(h) == 32 for h in want)
        for x in events:
            try:
                e = decode_event(x, N)
            except WireError:
                continue
            assert 0 <= e.creator < N and 0 <= e.seq < MAX_INDEX and 0 <= e.timestamp < 2 ** 63
            assert len(e.signature) == 64 and len(e.self_parent) in (0, 32) and len(e.other_parent) in (0, 32)
            e.hash                          # hashable (every field fits the bytes it is hashed as)
    for raw in msgs["events"]:
        try:
            sender, last, named, events, want, pooled, silent = RelayMessage.parse(raw, N)
        except WireError:
            continue
        ok += 1
        assert 0 <= sender < N and -1 <= named < N and 0 <= want <= N and (silent is None or 0 <= silent < N)
        assert all(isinstance(t, bytes) for t in pooled)
    for raw in msgs["sth"]:
        try:
            t, log, peer, size, root, sig, proofs = TreeHead.parse(raw, N)
        except WireError:
            continue
        ok += 1
        assert t in ("req", "cos", "nack") and 0 <= log < N and 0 <= peer < N and 0 <= size < MAX_INDEX
        assert (proofs is None) == (t != "req")
    for raw in msgs["store"]:
        try:
            uav, pub, event, proof, sig = CriticalEvent.parse(raw)
        except WireError:
            continue
        ok += 1
        assert 0 <= uav < 2 ** 32 and len(pub) == 32 and len(sig) == 64 and isinstance(event, str)
    assert ok > 50          # the mutations leave some messages valid: the checks above ran


def test_the_dht_schemas_and_the_ordered_stream_raise_only_their_own_errors():
    from hfgat.decisions import OrderedQuorum, ordered_message
    from hfgat.dht_wire import Call, Reply, Request, record_from_wire, record_to_wire
    from ledger.peer import peer_key
    from hfgat.identity import public_bytes
    from hfgat.records import RecordError, sign

    rng = random.Random(2)
    key = peer_key(3, 0)
    rec = record_to_wire(sign(key, b"value", 1, b"salt"))
    bodies = _mutations({"op": "store", "target": bytes(32), "record": rec, "cas": None}, rng, 300)
    bodies += _mutations({"op": "store_many", "items": [[bytes(32), rec, None]]}, rng, 100)
    bodies += [{"op": "store", "target": bytes(32), "record": [rng.choice(EXTREMES) if rng.random() < 0.3 else v
                                                             for v in rec]} for _ in range(200)]
    for body in _packed(bodies) + _random_bytes(rng, 200):
        try:
            call = Call.parse(body)
        except WireError:
            continue
        if call.record is not None:
            call.record.key             # a Record of the right types
            assert 0 <= call.record.seq < 2 ** 63
    envelopes = _mutations({"body": b"x", "pub": public_bytes(key), "sig": bytes(64)}, rng, 200)
    for raw in _packed(envelopes) + _random_bytes(rng, 200):
        try:
            Request.parse(raw)
        except WireError:
            pass
    for raw in _packed(_mutations({"ok": True, "nodes": [bytes(32)], "record": rec, "results": [{}]}, rng, 300)):
        try:
            Reply.parse(raw)
        except WireError:
            pass
    for x in [[rng.choice(EXTREMES) if rng.random() < 0.4 else v for v in rec] for _ in range(300)] + EXTREMES:
        try:
            record_from_wire(x).verify()
        except RecordError:
            pass
    keys = [peer_key(3, i) for i in range(N)]
    q = OrderedQuorum("hfgat/fuzz", [public_bytes(k) for k in keys])
    good = msgpack.unpackb(ordered_message(keys[0], "hfgat/fuzz", 0, 0, b"quarantine region=0 uav=1"), raw=False)
    for raw in _packed(_mutations(good, rng, 400)) + _random_bytes(rng, 300):
        try:
            q.offer(raw, 0.0)
        except WireError:
            pass
    assert q.counts["applied"] == 0


def test_audit_records_read_back_refuse_extreme_and_mistyped_fields_with_value_error():
    """``hfgat audit verify`` reads records from files anyone may have written: a field
    of the wrong type or out of range (infinite or huge numbers, a base64 field that is
    no string) raised OverflowError or AttributeError (a traceback), or verify() did on
    a UAV id or a log index too big for its bytes. Now each is ValueError("not an audit
    record"), and verify() judges only well-formed records."""
    from ledger.audit import AuditRecord, build_log, verify
    from ledger.peer import peer_key
    from hfgat.identity import public_bytes

    peers = [peer_key(4, i) for i in range(N)]
    rec = build_log([(3, peer_key(5, 0), "reflexive|uav=3|t=1.00", b"proof")], peers)[0]
    d = json.loads(rec.to_json())
    fields = msgpack.unpackb(rec.to_bytes(), raw=False)
    rng = random.Random(3)
    cases = [json.dumps({**d, "uav": 2 ** 40}), json.dumps({**d, "log": 2 ** 20}), json.dumps({**d, "uav_pub": 5}),
             json.dumps({**d, "tree_size": 1e300}), json.dumps({**d, "cosignatures": [[0, 7]]})]
    cases.append(json.dumps(d).replace('"uav": 3', '"uav": Infinity'))
    for _ in range(300):
        m = dict(d)
        m[rng.choice(list(m))] = rng.choice([v for v in EXTREMES if not isinstance(v, bytes)])
        cases.append(json.dumps(m))
    for text in cases:
        try:
            got = AuditRecord.from_json(text)
        except ValueError as exc:
            assert "not an audit record" in str(exc)
            continue
        assert isinstance(verify(got, [public_bytes(p) for p in peers]), list)
    for _ in range(300):
        m = list(fields)
        m[rng.randrange(len(m))] = rng.choice(EXTREMES)
        try:
            got = AuditRecord.from_bytes(msgpack.packb(m))
        except ValueError as exc:
            assert "not an audit record" in str(exc)
            continue
        assert isinstance(verify(got, [public_bytes(p) for p in peers]), list)
    assert AuditRecord.from_json(rec.to_json()) == rec and AuditRecord.from_bytes(rec.to_bytes()) == rec


# ------------------------------------------------------------------- a live run
@pytest.mark.slow
def test_four_peer_processes_survive_a_few_hundred_fuzzed_messages_on_every_key_and_still_agree(tmp_path):
    import zenoh

    from compliance.entry import critical_event
    from hfgat.decisions import MAX_AHEAD, MAX_TX_BYTES, DecisionStream, ordered_message, sign_decision, submit_peers
    from hfgat.identity import region_key, uav_key
    from hfgat.proc import stop_processes
    from hfgat.zconf import client_config
    from hfgat.dht_wire import REQ_TAG, record_to_wire
    from ledger.dht import id_hex
    from ledger.kademlia import node_id
    from ledger.peer import peer_key
    from hfgat.identity import public_bytes
    from hfgat.records import sign
    from test_ledger_peers import _put, _start_peers, _watch

    run = "fuzzrun"
    region = region_key(7, 0)
    registry = tmp_path / "uavs.json"
    registry.write_text(json.dumps([public_bytes(uav_key(7, u)).hex() for u in range(8)]))
    cfg = {"uav_keys": str(registry), "ledger": {"authority_keys": [public_bytes(region).hex()]}, "sth_interval_s": 0.5}
    ep, procs = _start_peers(tmp_path, run, N, {i: cfg for i in range(N)})
    from hfgat.keys import Keys

    keys = Keys(run)
    pubs = [public_bytes(peer_key(7, i)) for i in range(N)]
    stream = DecisionStream(keys.base, pubs, [public_bytes(region)])
    lock = threading.Lock()
    # afterwards, region-signed decisions: where each peer's own stream puts them
    txs = [sign_decision(region, keys.base, b"quarantine region=0 uav=%d by=fuzz" % k) for k in range(3)]
    texts = [tx.rsplit(b" sig=", 1)[0] for tx in txs]
    where = {i: {} for i in range(N)}              # per peer, tx -> index
    applied, refused, crashed = [], [0], []

    def on_order(sample):
        raw = sample.payload.to_bytes()
        with lock:
            try:
                applied.extend(text for _, text in stream.offer(raw, time.monotonic()))
            except WireError:
                refused[0] += 1
            except Exception as exc:            # the ordered stream's parser must raise nothing else
                crashed.append(repr(exc))
            try:
                m = msgpack.unpackb(raw, raw=False)
                if m["tx"] in txs and str(sample.key_expr) == keys.ledger_ordered(m["peer"]):
                    where[m["peer"]].setdefault(m["tx"], m["index"])
            except Exception:
                pass                            # fuzz: not a copy of the decisions the test watches

    rng = random.Random(18)
    msgs = _peer_messages(rng, 12)
    # schema-valid but extreme: a vector claiming everything, pooled decisions nobody
    # signed, the longest decision, heads of the largest size, a UAV id at the top of its range
    top = 2 ** 53 - 1
    msgs["events"] += _packed([{**RELAY, "last": [top] * N, "next": 3, "want": N, "txs": [b"x" * 512] * 50}])
    msgs["sync"] += _packed([{**SYNC, "last": [top] * N, "want": [os.urandom(32) for _ in range(64)]}])
    msgs["sth"] += _packed([{**STH, "size": top}, {**STH, "t": "nack", "sig": b"", "size": top}])
    msgs["store"] += _packed([{**_store_template(), "uav": 2 ** 32 - 1}])
    submits = _random_bytes(rng, 20) + [b"x" * (MAX_TX_BYTES + 1), b"quarantine region=0 uav=3"]
    submits += [sign_decision(region, keys.base, b"coordinator region=0 uav=999999999 was=0"),
                sign_decision(region, keys.base, b"quarantine region=0 uav=" + b"9" * 300)]
    # the ordered stream: random bytes, mutated copies, an outsider's, and a Byzantine
    # member's own signatures on decisions never ordered (far ahead and at the start)
    good = msgpack.unpackb(ordered_message(peer_key(7, 0), keys.base, 0, 0, b"quarantine region=0 uav=1"), raw=False)
    ordered = _random_bytes(rng, 20) + _packed(_mutations(good, rng, 40))
    ordered += [ordered_message(peer_key(9, 1), keys.base, 1, 0, b"quarantine region=0 uav=2"),
                ordered_message(peer_key(7, 0), keys.base, 0, MAX_AHEAD - 1, b"x" * MAX_TX_BYTES)]
    ordered += [ordered_message(peer_key(7, 0), keys.base, 0, i, b"quarantine region=0 uav=6") for i in range(3)]
    # the DHT: random bytes, a forged envelope, signed requests with extreme bodies, and a
    # valid record with the largest sequence number
    caller = peer_key(11, 0)

    def signed(body):
        b = msgpack.packb(body)
        return msgpack.packb({"body": b, "pub": public_bytes(caller), "sig": caller.sign(REQ_TAG + b)})

    rec = record_to_wire(sign(caller, b"value", 1, b"fuzz"))
    dht = _random_bytes(rng, 15) + [msgpack.packb({"body": b"x", "pub": public_bytes(caller), "sig": bytes(64)})]
    dht += [signed(b) for b in _mutations({"op": "store", "target": bytes(32), "record": rec, "cas": None}, rng, 20)]
    dht += [signed({"op": "store", "target": sign(caller, b"v", 2 ** 63 - 1).key,
                    "record": record_to_wire(sign(caller, b"v", 2 ** 63 - 1)), "cas": None})]
    sent = {"events": len(msgs["events"]), "per peer": sum(len(msgs[k]) for k in ("sync", "sth", "store"))
            + len(submits) + len(ordered) + len(dht)}
    try:
        with zenoh.open(client_config([ep])) as s:
            ls, sub = _watch(s, keys, N, on_order)
            pending = []
            for raw in msgs["events"]:
                _put(s, keys.ledger_events, raw)
            for i in range(N):
                for kind, key in (("sync", keys.ledger_sync(i)), ("sth", keys.ledger_sth(i)),
                                  ("store", keys.ledger_store(i))):
                    for raw in msgs[kind]:
                        _put(s, key, raw)
                for raw in submits:
                    _put(s, keys.ledger_submit(i), raw)
                for raw in ordered:
                    _put(s, keys.ledger_ordered(i), raw)
                for raw in dht:     # fired together; the replies (if any) are not awaited
                    pending.append(s.get(keys.dht(id_hex(node_id(pubs[i]))), payload=raw, timeout=0.3))
            time.sleep(0.5)
            # afterwards: a critical event through each peer (every worker still stores
            # proofs), and region-signed decisions, each through two peers
            for i in range(N):
                _put(s, keys.ledger_store(i), critical_event(uav_key(7, 1 + i), 1 + i, 2.0, "reflexive", 50.0, 8.0,
                                                             400.0, 15.0))
            for k, tx in enumerate(txs):
                for j in submit_peers(k, N):
                    _put(s, keys.ledger_submit(j), tx)
                time.sleep(0.05)

            def done():
                with lock:
                    return (all(len(where[i]) == len(txs) for i in range(N)) and set(texts) <= set(applied)) \
                        or any(p.poll() is not None for p in procs)

            wait_for(done, 40, "every peer to order the decisions, and them to take effect")
            def stored_uavs():
                got = set()
                for f in (tmp_path / "audit").glob("*.json") if (tmp_path / "audit").is_dir() else ():
                    try:
                        got.add(json.loads(f.read_text())["uav"])
                    except (OSError, ValueError):
                        pass                    # being written
                return got

            wait_for(lambda: set(range(1, N + 1)) <= stored_uavs(), 30, "an audit record of each peer's critical event")
            assert [p.poll() for p in procs] == [None] * (N + 1), "a process died"
            sub.undeclare()
            ls.undeclare()
    finally:
        stop_processes(procs)
    with lock:
        assert crashed == [] and refused[0] > 0
        # every peer published each decision at the same index of its order, and the
        # process reading the order took them in that order (and nothing forged)
        assert all(where[i] == where[0] for i in range(N)), where
        assert [t for t in applied if t in texts] == [texts[k] for k in sorted(range(3), key=lambda k: where[0][txs[k]])]
        assert b"quarantine region=0 uav=6" not in applied and b"quarantine region=0 uav=2" not in applied
    res = [json.loads((tmp_path / f"ledger-{i}.json").read_text()) for i in range(N)]
    # ... and the peers' consensus orders of events agree (one a prefix of the next)
    ev_orders = sorted((r["order"] for r in res), key=len)
    assert all(o[:len(ev_orders[0])] == ev_orders[0] for o in ev_orders) and ev_orders[0]
    assert len({r["ordered_transactions"] for r in res}) == 1
    for r in res:
        by = r["malformed_by_key"]
        assert r["callback_errors"] == 0, (r["peer"], r["callback_errors_by_where"])
        assert all(by[k] > 0 for k in ("events", "sync", "sth", "store", "submit", "dht")), (r["peer"], by)
        assert r["malformed"] == sum(by.values()) and r["malformed"] < sent["events"] + sent["per peer"]
        assert r["audit"]["logged"] >= 1 and r["audit"]["audit_records_stored"] >= 1, r["audit"]
        assert r["audit"]["submissions_unauthorized"] > 0
