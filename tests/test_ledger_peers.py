"""Integration: ledger peer processes reach one order over Zenoh gossip."""

import json
import subprocess
import sys
import time

import msgpack
import pytest

from conftest import ROOT, run_hfgat, wait_for

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("gossip", ["relay", "push"])
def test_four_peer_processes_order_submitted_transactions_identically(tmp_path, gossip):
    import zenoh

    from hfgat.decisions import submit, submit_peers
    from hfgat.keys import Keys
    from hfgat.proc import stop_processes
    from hfgat.zconf import client_config

    n = 4
    ep, procs = _start_peers(tmp_path, "ledgertest", n, {i: {"gossip": gossip} for i in range(n)})
    try:
        keys = Keys("ledgertest")
        got = {i: [] for i in range(n)}

        def on_order(sample):
            m = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
            got[m["peer"]].append((m["index"], m["tx"]))

        with zenoh.open(client_config([ep])) as s:
            ls, sub = _watch(s, keys, n, on_order)
            txs = [f"quarantine uav {k}".encode() for k in range(20)]
            for k, tx in enumerate(txs):
                # through any peer; the odd ones through two at once, as a regional server
                # submits (SUBMIT_COPIES): each must still take effect once
                submit(s, keys, tx, submit_peers(k % n, n, 1 + k % 2))
                time.sleep(0.02)
            wait_for(lambda: all(len(got[i]) >= len(txs) for i in range(n)), 60, "every peer to order every transaction")
            time.sleep(0.5)         # a decision ordered twice would be published twice by now
            assert all(len(got[i]) == len(txs) for i in range(n)), {i: len(got[i]) for i in range(n)}
            sub.undeclare()
            ls.undeclare()
        orders = [[tx for _, tx in sorted(got[i])][:len(txs)] for i in range(n)]
        assert all(o == orders[0] for o in orders)
        assert sorted(orders[0]) == sorted(txs)
    finally:
        stop_processes(procs)
    res = [json.loads((tmp_path / f"ledger-{i}.json").read_text()) for i in range(4)]
    lat = [x for r in res for x in r["consensus_latency_ms"]]
    assert lat and all(r["forkers"] == [] for r in res)
    assert all(r["gossip"] == gossip for r in res)
    named = sum(r["relay"]["made_named"] for r in res)
    # relay: the chain (events made because a member was named) carried the consensus;
    # push makes no named events
    assert (named > 50) if gossip == "relay" else named == 0, named


@pytest.mark.parametrize("identities", ["seed", "key files"])
def test_a_decision_takes_effect_once_f_plus_1_peer_processes_signed_it_and_a_forged_copy_never(tmp_path, identities):
    import threading

    import zenoh

    from hfgat.decisions import DecisionStream, OrderedQuorum, ordered_message, sign_decision, submit
    from hfgat.identity import region_key
    from hfgat.errors import WireError
    from hfgat.keys import Keys
    from hfgat.proc import stop_processes
    from hfgat.zconf import client_config
    from ledger.peer import load_key, peer_key
    from hfgat.identity import public_bytes

    n, run = 4, "ledgerquorum"
    if identities == "seed":
        extra, pubs, byzantine = None, [public_bytes(peer_key(7, i)) for i in range(n)], peer_key(7, 0)
    else:
        # hfgat ledger-keys: keys no seed can derive; the seed's keys are then outsiders'
        made = run_hfgat("ledger-keys", "--peers", str(n), "--out", str(tmp_path / "keys"), timeout=60)
        assert made.returncode == 0, made.stderr
        members = json.loads((tmp_path / "keys" / "members.json").read_text())
        extra = {i: {"key_file": str(tmp_path / "keys" / f"peer{i}.pem"), "ledger": {"peer_keys": members}} for i in range(n)}
        pubs, byzantine = [bytes.fromhex(h) for h in members], load_key(str(tmp_path / "keys" / "peer0.pem"))
    ep, procs = _start_peers(tmp_path, run, n, extra)
    try:
        keys = Keys(run)
        quorum = OrderedQuorum(keys.base, pubs)
        # and what a regional server acts on: also signed by the region's authority
        region = region_key(7, 0)
        stream = DecisionStream(keys.base, pubs, [public_bytes(region)])
        lock = threading.Lock()
        applied, refused, streams, acted = [], [], {i: [] for i in range(n)}, []

        def on_order(sample):
            raw = sample.payload.to_bytes()
            with lock:
                try:
                    applied.extend(quorum.offer(raw, time.monotonic()))
                    acted.extend(text for _, text in stream.offer(raw, time.monotonic()))
                except WireError as exc:
                    refused.append(str(exc))
                m = msgpack.unpackb(raw, raw=False)
                streams[m["peer"]].append((m["index"], m["tx"]))

        with zenoh.open(client_config([ep])) as s:
            ls, sub = _watch(s, keys, n, on_order)
            forged = b"quarantine region=0 uav=9"
            # peer 0 turned Byzantine: its own valid signature on a decision never ordered,
            # at the first place of the order; and an outsider signing as peer 1
            s.put(keys.ledger_ordered(0), ordered_message(byzantine, keys.base, 0, 0, forged))
            s.put(keys.ledger_ordered(1), ordered_message(peer_key(8, 1), keys.base, 1, 0, forged))
            # peers configured without authority keys order any decision (these are unsigned)
            txs = [f"quarantine region=0 uav={k}".encode() for k in range(5)]
            txs.append(sign_decision(region, keys.base, b"quarantine region=0 uav=5 by=region0.0"))
            for k, tx in enumerate(txs):
                submit(s, keys, tx, [k % n])
                time.sleep(0.02)
            wait_for(lambda: len(applied) >= len(txs), 60, "every decision to take effect")
            time.sleep(0.3)
            sub.undeclare()
            ls.undeclare()
        with lock:
            honest = [tx for _, tx in sorted(streams[2])]     # nobody forged peer 2's stream
            assert applied == honest[:len(applied)] and sorted(applied) == sorted(txs)
            assert forged not in applied
            assert refused == ["ordered decision with a bad signature of peer 1"]
            # the forged copy came first: peer 0's own copy of index 0 conflicts with it, or
            # comes after the other three made the true one take effect
            assert quorum.counts["applied"] == len(txs) and quorum.counts["conflicting"] <= 1
            assert acted == [b"quarantine region=0 uav=5 by=region0.0"] and stream.unauthorized == 5
    finally:
        stop_processes(procs)


def test_relay_decisions_submitted_while_a_chain_runs_go_into_the_next_named_members_events(tmp_path):
    """All decisions through peer 0: the other members carry some of them (pooled:
    without the pool none, as only peer 0 holds them; with it 9-19 of 40 here, fewer the
    faster the hops, as the pooled copy must reach the next named member before its
    name does), and each still takes effect exactly once at every peer."""
    import zenoh

    from hfgat.proc import stop_processes
    from hfgat.zconf import client_config

    n, run = 4, "pooltest"
    ep, procs = _start_peers(tmp_path, run, n)
    try:
        with zenoh.open(client_config([ep])) as s:
            keys, got, ls, sub = _watch_orders(s, run, n)
            for bad in ([1, 2], [b"x" * 600]):      # not bytes; longer than a pooled decision may be
                s.put(keys.ledger_events, msgpack.packb({"from": 1, "last": [-1] * n, "next": -1, "events": [],
                                                         "txs": bad}), congestion_control=zenoh.CongestionControl.BLOCK)
            txs = [f"quarantine uav {k}".encode() for k in range(40)]
            for tx in txs:
                s.put(keys.ledger_submit(0), tx, congestion_control=zenoh.CongestionControl.BLOCK)
                time.sleep(0.015)
            wait_for(lambda: all(len(got[i]) >= len(txs) for i in range(n)), 60, "every peer to order every decision")
            time.sleep(0.5)         # a decision taken twice would be published twice by now
            sub.undeclare()
            ls.undeclare()
    finally:
        stop_processes(procs)
    assert all(sorted(got[i]) == sorted(txs) for i in range(n))
    res = [json.loads((tmp_path / f"ledger-{i}.json").read_text()) for i in range(n)]
    pooled = sum(r["relay"]["pool_taken"] for r in res if r["peer"] != 0)
    assert pooled >= len(txs) // 10, (pooled, [r["relay"] for r in res])
    assert res[0]["relay"]["pool_taken"] == 0      # its own decisions are not pooled to itself
    assert sum(r["malformed"] for r in res if r["peer"] != 1) == 2 * (n - 1)   # dropped and counted


def test_a_decision_submitted_alone_costs_a_short_chain_that_ends_once_every_member_ordered_it(tmp_path):
    """Relay: a member named when nothing waits at it answers while the naming message's
    want budget lasts (a member that still waits named within the last `peers` hops), so
    the chain neither stalls on members that ordered already nor runs on after everyone
    has: decisions 0.6 s apart each cost a few tens of events (a quarter second of
    lingering after each order made ~260 each here: 1043 for 4)."""
    import zenoh

    from hfgat.proc import stop_processes
    from hfgat.zconf import client_config

    n, run, k = 5, "wanttest", 4
    ep, procs = _start_peers(tmp_path, run, n)
    try:
        with zenoh.open(client_config([ep])) as s:
            keys, got, ls, sub = _watch_orders(s, run, n)
            s.put(keys.ledger_events, msgpack.packb({"from": 1, "last": [-1] * n, "next": -1, "events": [],
                                                     "want": 99}), congestion_control=zenoh.CongestionControl.BLOCK)
            txs = [f"quarantine uav {j}".encode() for j in range(k)]
            for j, tx in enumerate(txs):
                s.put(keys.ledger_submit(j % n), tx, congestion_control=zenoh.CongestionControl.BLOCK)
                wait_for(lambda: all(len(got[i]) > j for i in range(n)), 30, "every peer to order the decision")
                time.sleep(0.6)
            sub.undeclare()
            ls.undeclare()
    finally:
        stop_processes(procs)
    assert all(got[i] == got[0] and sorted(got[0]) == sorted(txs) for i in range(n))
    res = [json.loads((tmp_path / f"ledger-{i}.json").read_text()) for i in range(n)]
    events = max(r["events"] for r in res)
    assert events <= 60 * k, (events, [r["relay"] for r in res])
    assert sum(r["relay"]["made_for_want"] for r in res) > 0, [r["relay"] for r in res]
    assert sum(r["malformed"] for r in res if r["peer"] != 1) == n - 1     # want out of range: dropped, counted


def test_relay_bridges_a_frozen_member_that_is_named(tmp_path):
    """A member frozen by SIGSTOP keeps its liveliness token (its connection stays up)
    but answers nothing: when it is named, its namer's resends go unanswered and the
    stall timer makes the chain go on past it; every other peer orders every decision.
    (A killed member's token goes within ms, and it is not named at all.)"""
    import signal

    import zenoh

    from hfgat.keys import Keys
    from hfgat.proc import stop_processes
    from hfgat.zconf import client_config

    n, run, dead = 5, "relayfrozen", 2
    ep, procs = _start_peers(tmp_path, run, n)
    got = {i: [] for i in range(n)}

    def on_order(sample):
        m = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
        got[m["peer"]].append(m["tx"])

    live = [i for i in range(n) if i != dead]
    try:
        keys = Keys(run)
        with zenoh.open(client_config([ep])) as s:
            ls, sub = _watch(s, keys, n, on_order)
            procs[1 + dead].send_signal(signal.SIGSTOP)
            txs = [f"quarantine uav {k}".encode() for k in range(30)]
            for k, tx in enumerate(txs):
                s.put(keys.ledger_submit(live[k % len(live)]), tx, congestion_control=zenoh.CongestionControl.BLOCK)
                time.sleep(0.03)
            wait_for(lambda: all(set(txs) <= set(got[i]) for i in live), 60, "every live peer to order every decision")
            sub.undeclare()
            ls.undeclare()
    finally:
        procs[1 + dead].send_signal(signal.SIGCONT)
        stop_processes(procs)
    res = [json.loads((tmp_path / f"ledger-{i}.json").read_text()) for i in live]
    assert all(got[i][:len(txs)] == got[live[0]][:len(txs)] for i in live)
    assert sum(r["relay"]["made_bridging"] for r in res) >= 1
    assert sum(r["relay"]["resent"] for r in res) >= 1


def test_ledger_peer_command_line_errors_exit_2(tmp_path):
    from conftest import run_hfgat

    keys = tmp_path / "keys"
    assert run_hfgat("ledger-keys", "--peers", "4", "--out", str(keys), timeout=60).returncode == 0
    again = run_hfgat("ledger-keys", "--peers", "4", "--out", str(keys), timeout=60)
    assert again.returncode == 2 and "not overwritten" in again.stderr
    (tmp_path / "junk.pem").write_text("not a key")
    for extra, match in ((["--key-file", str(keys / "peer0.pem"), "--members", str(keys / "members.json")],
                          "not member 1's"),
                         (["--key-file", str(keys / "peer1.pem")], "give both"),
                         (["--key-file", str(tmp_path / "junk.pem"), "--members", str(keys / "members.json")],
                          "neither a PEM private key"),
                         (["--key-file", str(keys / "peer1.pem"), "--members", str(tmp_path / "nosuch.json")],
                          "--members"),
                         (["--authority-keys", str(tmp_path / "junk.pem")], "--authority-keys"),
                         (["--uav-keys", str(keys / "peer0.pem")], "uav_keys")):
        r = run_hfgat("ledger-peer", "--run", "x", "--connect", "tcp/127.0.0.1:1", "--index", "1", "--peers", "4",
                      *extra, timeout=60)
        assert r.returncode == 2 and match in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    r = run_hfgat("ledger-peer", "--run", "x", "--connect", "tcp/127.0.0.1:1", "--index", "5", "--peers", "4", timeout=60)
    assert r.returncode == 2 and "index" in r.stderr
    r = run_hfgat("ledger-peer", "--run", "bad/run", "--connect", "tcp/127.0.0.1:1", "--index", "0", "--peers", "4",
                  timeout=60)
    assert r.returncode == 2 and "run id" in r.stderr
    r = run_hfgat("ledger-peer", "--run", "x", "--connect", "tcp/127.0.0.1:1", "--index", "0", "--peers", "4",
                  "--gossip", "flood", timeout=60)
    assert r.returncode == 2 and "relay or push" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = run_hfgat("ledger-peer", "--run", "x", "--connect", "tcp/127.0.0.1:1", "--index", "0", "--peers", "4",
                  "--sth-interval-s", "0", timeout=60)
    assert r.returncode == 2 and "sth_interval_s: expected more than 0" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def _watch_orders(session, run, n):
    """The run's keys and, per peer, the decisions it publishes as ordered (filled as they
    come), once all n ledger peers are alive; and the two subscribers."""
    from hfgat.keys import Keys

    got = {i: [] for i in range(n)}

    def on_order(sample):
        m = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
        got[m["peer"]].append(m["tx"])

    keys = Keys(run)
    return (keys, got) + _watch(session, keys, n, on_order)


def _watch(session, keys, n, on_order):
    """Subscribe to the peers' ordered streams once all n ledger peers are alive."""
    alive = set()
    ls = session.liveliness().declare_subscriber(keys.alive("ledger", "*"), lambda x: alive.add(str(x.key_expr)),
                                                 history=True)
    sub = session.declare_subscriber(keys.ledger_ordered("*"), on_order)
    wait_for(lambda: len(alive) == n, 60, f"{n} ledger peers")
    return ls, sub


def _start_peers(tmp_path, run, n, extra=None):
    from hfgat.zconf import free_port, tcp_endpoint, wait_port

    port = free_port()
    ep = tcp_endpoint("127.0.0.1", port)
    from hfgat.proc import stop_processes

    procs = [subprocess.Popen([sys.executable, "-m", "hfgat.router", "--listen", ep, "--run", run], cwd=ROOT,
                              start_new_session=True)]
    try:
        wait_port("127.0.0.1", port, 20)
        for i in range(n):
            cfg = tmp_path / f"peer{i}.json"
            # an extra "ledger" table adds to the membership (peer_keys, authority_keys)
            more = dict((extra or {}).get(i, {}))
            ledger = {"peers": n, **more.pop("ledger", {})}
            cfg.write_text(json.dumps({"run": run, "connect": [ep], "index": i, "ledger": ledger, "seed": 7,
                                       "out": str(tmp_path), **more}))
            procs.append(subprocess.Popen([sys.executable, "-m", "ledger", "--config", str(cfg)], cwd=ROOT,
                                          start_new_session=True, stderr=open(tmp_path / f"peer{i}.log", "w")))
    except BaseException:
        stop_processes(procs)
        raise
    return ep, procs


def test_critical_event_proofs_are_checked_logged_cosigned_and_stored_in_the_dht(tmp_path):
    import zenoh

    from compliance.entry import critical_event
    from hfgat.identity import uav_key
    from hfgat.keys import Keys
    from hfgat.proc import stop_processes
    from hfgat.zconf import client_config
    from ledger.audit import AuditRecord, verify
    from ledger.peer import peer_key
    from hfgat.identity import public_bytes

    n, run = 4, "prooftest"
    registry = tmp_path / "uavs.json"
    registry.write_text(json.dumps([public_bytes(uav_key(7, u)).hex() for u in range(10)]))
    ep, procs = _start_peers(tmp_path, run, n, {i: {"uav_keys": str(registry), "sth_interval_s": 0.5} for i in range(n)})
    keys = Keys(run)
    try:
        with zenoh.open(client_config([ep])) as s:
            alive = set()
            ls = s.liveliness().declare_subscriber(keys.alive("ledger", "*"), lambda x: alive.add(str(x.key_expr)),
                                                   history=True)
            wait_for(lambda: len(alive) == n, 60, "4 ledger peers")
            good = [critical_event(uav_key(7, u), u, 1.0 + u, "reflexive", 50.0 + u, 8.0, 400.0, 15.0) for u in range(3)]
            forged = msgpack.unpackb(critical_event(uav_key(7, 5), 5, 2.0, "reflexive", 60.0, 8.0, 400.0, 15.0), raw=False)
            forged["event"] = "reflexive|uav=5|t=9.00"           # the signature no longer covers it
            other = msgpack.unpackb(critical_event(uav_key(7, 6), 6, 2.0, "geofence", 60.0, 8.0, 400.0, 15.0), raw=False)
            bad_proof = dict(other)
            bad_proof["proof"] = other["proof"][:-40] + bytes(40)
            from hfgat.ledger_wire import entry_signed_part
            bad_proof["sig"] = uav_key(7, 6).sign(entry_signed_part(6, other["event"], bad_proof["proof"]))
            # UAV 5 signs a valid event in UAV 2's name with its own key
            impostor = critical_event(uav_key(7, 5), 2, 3.0, "reflexive", 60.0, 8.0, 400.0, 15.0)
            for k, m in enumerate(good + [msgpack.packb(forged), msgpack.packb(bad_proof), b"\x93junk", impostor]):
                s.put(keys.ledger_store(k % n), m, congestion_control=zenoh.CongestionControl.BLOCK)
            wait_for(lambda: len(list((tmp_path / "audit").glob("*.json"))) >= 3 if (tmp_path / "audit").is_dir()
                     else False, 60, "three audit records")
            time.sleep(0.5)
            ls.undeclare()
    finally:
        stop_processes(procs)
    res = [json.loads((tmp_path / f"ledger-{i}.json").read_text()) for i in range(n)]
    assert sum(r["audit"]["logged"] for r in res) == 3        # each in the log of the peer that took it
    assert sum(r["audit"]["proofs_rejected"] for r in res) == 4
    reasons = {}
    for r in res:
        for k, v in r["audit"]["reject_reasons"].items():
            reasons[k] = reasons.get(k, 0) + v
    assert reasons == {"bad signature": 1, "proof does not verify": 1, "malformed": 1, "not the UAV's registered key": 1}
    assert sum(r["audit"]["audit_records_stored"] for r in res) == 3
    # each stored record's delay from intake, in ms, under the configured tree-head interval
    delays = [d for r in res for d in r["audit"]["record_delays_ms"]]
    assert len(delays) == 3 and all(0 < d < 5000 for d in delays), delays
    assert all(r["audit"]["sth_interval_s"] == 0.5 for r in res)
    pubs = [public_bytes(peer_key(7, i)) for i in range(n)]
    for f in (tmp_path / "audit").glob("*.json"):
        rec = AuditRecord.from_json(f.read_text())
        assert verify(rec, pubs, [public_bytes(uav_key(7, u)) for u in range(10)]) == []
        assert 3 * len(rec.cosignatures) >= 2 * n
        # checked against another registry, the record's key is not its UAV's
        assert "not UAV" in verify(rec, pubs, [public_bytes(uav_key(8, u)) for u in range(10)])[0]
    # every peer holds the stored records (k = 20 > n: every node is among the k closest)
    assert all(r["dht"]["records_held"] == 3 for r in res)


def test_a_forking_peer_process_is_detected_and_the_honest_peers_still_agree(tmp_path):
    import zenoh

    from hfgat.keys import Keys
    from hfgat.proc import stop_processes
    from hfgat.zconf import client_config

    n, run, bad = 5, "forktest", 4
    ep, procs = _start_peers(tmp_path, run, n, {bad: {"behaviour": "fork"}})
    keys = Keys(run)
    got = {i: [] for i in range(n)}

    def on_order(sample):
        m = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
        got[m["peer"]].append((m["index"], m["tx"]))

    try:
        with zenoh.open(client_config([ep])) as s:
            ls, sub = _watch(s, keys, n, on_order)
            txs = [f"adopt model region=0 version={k}".encode() for k in range(15)]
            for k, tx in enumerate(txs):
                s.put(keys.ledger_submit(k % (n - 1)), tx, congestion_control=zenoh.CongestionControl.BLOCK)
                time.sleep(0.05)
            wait_for(lambda: all(len([t for _, t in got[i] if t in txs]) >= len(txs) for i in range(n - 1)), 90,
                     "every honest peer to order every decision")
            # one more decision ordered everywhere before the peers stop: the evidence of a
            # fork made late in the run (its second twin goes to one peer, which then relays
            # it) has a whole consensus round trip to reach every honest peer (on a loaded
            # machine, beside a CPU hog, one run ended with an honest peer that had not
            # detected the fork, likely for this)
            last = b"adopt model region=0 version=last"
            s.put(keys.ledger_submit(0), last, congestion_control=zenoh.CongestionControl.BLOCK)
            wait_for(lambda: all(any(t == last for _, t in got[i]) for i in range(n - 1)), 90,
                     "every honest peer to order the last decision")
            sub.undeclare()
            ls.undeclare()
    finally:
        stop_processes(procs)
    res = [json.loads((tmp_path / f"ledger-{i}.json").read_text()) for i in range(n - 1)]
    assert all(r["forkers"] == [bad] for r in res), [r["forkers"] for r in res]
    orders = [[t for _, t in sorted(got[i])] for i in range(n - 1)]
    k = min(len(o) for o in orders)
    assert all(o[:k] == orders[0][:k] for o in orders)
    assert set(txs) <= set(orders[0])


def test_a_witness_cosigns_only_heads_that_extend_the_last_one_it_cosigned(tmp_path):
    """A split view: log 1 shows this witness a head, then a head of a different
    history of the same size and a longer one that does not extend the first. The
    witness co-signs the first and the honest extension (checked by the RFC 9162
    consistency proof), and refuses the others, saying which head it last co-signed."""
    import zenoh

    from hfgat.keys import Keys
    from hfgat.proc import stop_processes
    from hfgat.zconf import client_config
    from ledger import merkle
    from hfgat.ledger_wire import sth_message
    from hfgat.membership import LedgerMembership
    from ledger.peer import LedgerPeer, PeerConfig

    ep, procs = _start_peers(tmp_path, "w", 0)
    try:
        with zenoh.open(client_config([ep])) as s:
            w = LedgerPeer(PeerConfig("w", (ep,), 0, LedgerMembership(4)), s, Keys("w"))
            sent = []
            w.meter.send = lambda pub, payload, kind: sent.append(msgpack.unpackb(payload, raw=False))
            honest = [merkle.leaf_hash(b"e%d" % i) for i in range(6)]
            forged = honest[:2] + [merkle.leaf_hash(b"x")] + honest[3:]

            def ask(hashes, size, from_size):
                proof = merkle.consistency_proof(from_size, hashes[:size]) if 0 < from_size < size else []
                w.log.witness(1, size, merkle.root_from_hashes(hashes[:size]), [[0, from_size, proof]])
                return sent[-1]

            first = ask(honest, 3, 0)
            assert first["t"] == "cos" and first["size"] == 3
            assert w.log.witnessed[1] == (3, merkle.root_from_hashes(honest[:3]))
            # the signature names log 1, size 3 and the root
            from ledger.peer import peer_key
            peer_key(0, 0).public_key().verify(first["sig"], sth_message(1, 3, first["root"]))
            other = ask(forged, 3, 0)                       # another history, same size
            assert other["t"] == "nack" and other["size"] == 3 and other["root"] == first["root"]
            assert ask(forged, 6, 3)["t"] == "nack"          # does not extend the co-signed head
            assert ask(honest, 6, 0)["t"] == "nack"          # no proof from the co-signed head
            ok = ask(honest, 6, 3)
            assert ok["t"] == "cos" and w.log.witnessed[1][0] == 6
            assert w.log.counts["sth_signed"] == 2 and w.log.counts["sth_refused"] == 3
            w.close()
    finally:
        stop_processes(procs)


def test_the_relay_never_passes_over_so_many_silent_members_that_rounds_stop(tmp_path):
    """Members that let the chain stall are passed over for a second, but a chain must
    keep visiting a supermajority (5 of 7) or no round advances: with four members
    silent, the two most recently silenced are passed over and the other two named. A
    crashed member (its token gone) or one known to fork is not named at all."""
    import zenoh

    from hfgat.keys import Keys
    from hfgat.proc import stop_processes
    from hfgat.zconf import client_config
    from hfgat.membership import LedgerMembership
    from ledger.peer import LedgerPeer, PeerConfig

    ep, procs = _start_peers(tmp_path, "sil", 0)
    try:
        with zenoh.open(client_config([ep])) as s:
            p = LedgerPeer(PeerConfig("sil", (ep,), 0, LedgerMembership(7)), s, Keys("sil"))
            relay = p.gossip.relay
            now = time.monotonic()

            def named(k=400):
                out = set()
                for _ in range(k):
                    j = relay.name_next(p.hg, time.monotonic())
                    relay.named_at[j] = time.monotonic()
                    out.add(j)
                return out

            assert named() == {1, 2, 3, 4, 5, 6}
            for j, ago in ((1, 0.4), (2, 0.3), (3, 0.2), (4, 0.1)):    # 4 silenced last
                relay.silent_until[j] = now + 1.0 - ago
            assert named() == {1, 2, 5, 6}          # 3 and 4 passed over, 1 and 2 not
            assert len(named() | {0}) >= p.hg.supermajority
            for j in (1, 2, 3):
                relay.silent_until[j] = 0.0
            assert named() == {1, 2, 3, 5, 6}       # one silent member left: passed over
            relay.gone.update({5, 6})                   # two crashed: nobody silent is passed over
            assert named() == {1, 2, 3, 4}
            p.hg.forkers.add(3)                     # a member known to fork is not named
            assert named() == {1, 2, 4}
            p.hg.forkers.discard(3)

            # a bridging peer says member 2 went silent; this peer heard from 2 a moment
            # ago (the bridging peer was the slow one) and doubts it, but takes it for 3
            class Sample:
                def __init__(self, msg):
                    self.payload = type("P", (), {"to_bytes": lambda _, b=msgpack.packb(msg): b})()

            relay.silent_until[:] = [0.0] * 7
            relay.heard_at[2], relay.heard_at[3] = time.monotonic(), time.monotonic() - 1.0
            for j in (2, 3):
                p._on_relay(Sample({"from": 1, "last": [-1] * 7, "next": -1, "events": [], "silent": j}))
            assert relay.silent_until[2] == 0.0 and relay.silent_until[3] > time.monotonic()
            assert relay.counts["silence_doubted"] == 1 and p.meter.malformed == 0
            p.close()
    finally:
        stop_processes(procs)


def test_a_log_asks_each_witness_alone_with_its_own_proof_and_not_again_once_it_cosigned(tmp_path):
    """Tree-head requests go to each witness's own key with that witness's consistency
    proof only; a retry asks only the witnesses whose co-signature is missing; the next
    head's request proves from the head each witness last co-signed."""
    import zenoh

    from hfgat.keys import Keys
    from hfgat.proc import stop_processes
    from hfgat.zconf import client_config
    from ledger import merkle
    from hfgat.ledger_wire import sth_message
    from hfgat.membership import LedgerMembership
    from ledger.peer import LedgerPeer, PeerConfig, peer_key

    ep, procs = _start_peers(tmp_path, "q", 0)
    try:
        with zenoh.open(client_config([ep])) as s:
            keys = Keys("q")
            log = LedgerPeer(PeerConfig("q", (ep,), 0, LedgerMembership(4)), s, keys)
            sent = []
            log.meter.send = lambda pub, payload, kind: sent.append((str(pub.key_expr),
                                                                     msgpack.unpackb(payload, raw=False)))
            hashes = [merkle.leaf_hash(b"e%d" % i) for i in range(6)]
            with log.lock:
                log.log.hashes = hashes[:3]
            log.log.request()
            assert sorted(k for k, _ in sent) == [keys.ledger_sth(w) for w in (1, 2, 3)]
            for key, m in sent:
                w = int(key.rsplit("/", 1)[1])
                assert m["t"] == "req" and m["size"] == 3 and m["proofs"] == [[w, 0, []]]
            root3 = merkle.root_from_hashes(hashes[:3])
            with log.lock:                                   # witness 1 co-signs; 2 and 3 do not answer
                log.log.add_cosig(1, 3, root3, peer_key(0, 1).sign(sth_message(0, 3, root3)))
                log.log.requested = (3, 0.0)                 # the retry is due
            sent.clear()
            log.log.request()
            assert sorted(k for k, _ in sent) == [keys.ledger_sth(w) for w in (2, 3)]
            with log.lock:
                log.log.add_cosig(2, 3, root3, peer_key(0, 2).sign(sth_message(0, 3, root3)))   # 3 of 4: co-signed
                assert log.log.cosigned[0] == 3
                log.log.hashes = hashes[:6]
                log.log.requested = (3, 0.0)
            sent.clear()
            log.log.request()
            got = {int(k.rsplit("/", 1)[1]): m["proofs"][0] for k, m in sent}
            assert set(got) == {1, 2, 3}
            assert got[1][1] == 3 and merkle.verify_consistency(3, 6, root3, merkle.root_from_hashes(hashes),
                                                               list(got[1][2]))
            assert got[3][1] == 0 and got[3][2] == []        # never co-signed: from nothing
            log.close()
    finally:
        stop_processes(procs)


def _put(session, key, obj):
    """One message on a ledger key, as any process on the bus could put it (msgpack,
    or raw bytes as they are)."""
    import zenoh

    session.put(key, obj if isinstance(obj, bytes) else msgpack.packb(obj),
                congestion_control=zenoh.CongestionControl.BLOCK)


def _order_and_check(session, keys, got, procs, n, txs, timeout=60):
    """Submit ``txs`` (one through each peer in turn) and wait until every peer ordered
    them all; every peer process must still be alive, and all publish one order."""
    for k, tx in enumerate(txs):
        _put(session, keys.ledger_submit(k % n), tx)
        time.sleep(0.02)
    wait_for(lambda: all(set(txs) <= set(got[i]) for i in range(n)) or any(p.poll() is not None for p in procs),
             timeout, "every peer to order every decision")
    assert [p.poll() for p in procs] == [None] * len(procs), "a process died"
    orders = [[t for t in got[i] if t in txs] for i in range(n)]
    assert all(o == orders[0] for o in orders) and sorted(orders[0]) == sorted(txs)


def test_a_list_where_an_integer_belongs_on_the_relay_key_kills_no_peer(tmp_path):
    """Issue 18, item 3: one relay message whose vector holds floats (the schema wants
    integers) was taken as the sender's vector, and the next push-sync to that member
    raised TypeError in the run loop of every other peer (3 of 4 died). It is dropped and
    counted; every peer stays up and goes on ordering. (Idle push-syncs every 100 ms, so
    that each peer picks member 1 within the idle second after the message: a valid
    message of member 1 would otherwise replace its vector first.)"""
    import zenoh

    from hfgat.proc import stop_processes
    from hfgat.zconf import client_config

    n, run = 4, "listint"
    ep, procs = _start_peers(tmp_path, run, n, {i: {"gossip_ms": 100.0} for i in range(n)})
    try:
        with zenoh.open(client_config([ep])) as s:
            keys, got, ls, sub = _watch_orders(s, run, n)
            _put(s, keys.ledger_events, {"from": 1, "last": [0.5, 0.5, 0.5, 0.5], "next": -1, "events": [],
                                         "want": 0, "txs": []})
            time.sleep(1.5)
            _order_and_check(s, keys, got, procs, n, [f"quarantine uav {k}".encode() for k in range(12)])
            sub.undeclare()
            ls.undeclare()
    finally:
        stop_processes(procs)
    res = [json.loads((tmp_path / f"ledger-{i}.json").read_text()) for i in range(n)]
    assert [r["malformed"] for r in res if r["peer"] != 1] == [1] * (n - 1), [r["malformed"] for r in res]
    assert all(r["malformed_by_key"]["events"] == r["malformed"] for r in res if r["peer"] != 1)
    assert all(r["callback_errors"] == 0 for r in res), [r["callback_errors_by_where"] for r in res]


def test_extreme_numbers_and_wrong_types_on_store_sth_sync_and_events_are_dropped_and_counted(tmp_path):
    """Issue 18, item 4: an infinite or huge number where an integer belongs on
    ``ledger/store/<i>`` killed that peer's worker thread (OverflowError: it stored no
    proof afterwards); on ``sth``, ``sync`` or ``events`` it raised out of the Zenoh
    callback, counted nowhere. Each such message is dropped and counted as malformed by
    the peer it reaches; every worker goes on logging and storing proofs, and consensus
    goes on."""
    import zenoh

    from compliance.entry import critical_event
    from hfgat.identity import uav_key
    from hfgat.proc import stop_processes
    from hfgat.zconf import client_config
    from hfgat.identity import public_bytes

    n, run = 4, "extremes"
    registry = tmp_path / "uavs.json"
    registry.write_text(json.dumps([public_bytes(uav_key(7, u)).hex() for u in range(8)]))
    ep, procs = _start_peers(tmp_path, run, n, {i: {"uav_keys": str(registry), "sth_interval_s": 0.5} for i in range(n)})
    inf, huge = float("inf"), 2 ** 64 - 1
    good = msgpack.unpackb(critical_event(uav_key(7, 0), 0, 1.0, "reflexive", 50.0, 8.0, 400.0, 15.0), raw=False)
    ev = [1, 0, b"", b"", 1, [], bytes(64)]             # an event of member 1 (its fields replaced below)

    def event_with(pos, value):
        e = list(ev)
        e[pos] = value
        return e

    store = [{**good, "uav": v} for v in (inf, 1e300, huge, "0", [0])]
    sth = [{"t": "req", "log": 1, "peer": 1, "size": 1, "root": bytes(32), "sig": bytes(64), "proofs": [], **bad}
           for bad in ({"log": inf}, {"size": 1e300}, {"peer": float("nan")}, {"size": huge}, {"root": 5})]
    sync = [{"from": 1, "last": [-1] * n, "head": None, "events": [], "want": [], **bad}
            for bad in ({"from": inf}, {"last": [huge] * n}, {"events": [event_with(4, 2 ** 63)]},
                        {"events": [event_with(1, inf)]}, {"want": [inf]})]
    events = [{"from": 2, "last": [-1] * n, "next": -1, "events": [], "want": 0, **bad}
              for bad in ({"from": inf}, {"next": 1e300}, {"events": [event_with(4, 2 ** 63)]},
                          {"want": huge}, {"last": [-1, -1, -1, inf]})]
    try:
        with zenoh.open(client_config([ep])) as s:
            keys, got, ls, sub = _watch_orders(s, run, n)
            for i in range(n):
                for m in store:
                    _put(s, keys.ledger_store(i), m)
                for m in sth:
                    _put(s, keys.ledger_sth(i), m)
                for m in sync:
                    _put(s, keys.ledger_sync(i), m)
            for m in events:
                _put(s, keys.ledger_events, m)
            time.sleep(0.5)
            # every worker still takes proofs in: one valid critical event through each peer
            for i in range(n):
                _put(s, keys.ledger_store(i), critical_event(uav_key(7, 1 + i), 1 + i, 2.0, "reflexive", 50.0, 8.0,
                                                             400.0, 15.0))
            _order_and_check(s, keys, got, procs, n, [f"quarantine uav {k}".encode() for k in range(8)])
            wait_for(lambda: (tmp_path / "audit").is_dir() and len(list((tmp_path / "audit").glob("*.json"))) >= n,
                     60, "an audit record of each peer's critical event")
            assert [p.poll() for p in procs] == [None] * len(procs)
            sub.undeclare()
            ls.undeclare()
    finally:
        stop_processes(procs)
    res = [json.loads((tmp_path / f"ledger-{i}.json").read_text()) for i in range(n)]
    for r in res:
        by = r["malformed_by_key"]
        assert (by["store"], by["sth"], by["sync"], by["events"]) == (5, 5, 5, 5), (r["peer"], by)
        assert r["malformed"] == 20 and r["callback_errors"] == 0, (r["peer"], r["callback_errors_by_where"])
        assert r["audit"]["logged"] == 1 and r["audit"]["audit_records_stored"] == 1, r["audit"]
        assert r["audit"]["reject_reasons"] == {"malformed": 5} and r["audit"]["sth_rejected"] == 5


def test_forged_events_with_made_up_parents_are_never_buffered_and_no_member_fills_the_buffer(tmp_path):
    """An event whose parents have not arrived waits in a buffer, and the peer asks for
    its parents. Before, it went in unchecked: forged events (any creator, made-up
    parents) pushed the true ones out of it and filled the requests with hashes nobody
    holds. Now its signature is checked first (a forged one is refused and counted), and
    once the buffer is full no member keeps more than its share."""
    import os

    import zenoh

    from hfgat.keys import Keys
    from hfgat.proc import stop_processes
    from hfgat.zconf import client_config
    from hfgat.ledger_wire import encode_event, make_event
    from ledger.gossip import MAX_WAITING
    from hfgat.membership import LedgerMembership
    from ledger.peer import LedgerPeer, PeerConfig, peer_key

    class Sample:
        def __init__(self, msg):
            self.payload = type("P", (), {"to_bytes": lambda _, b=msgpack.packb(msg): b})()

    def sync(events):
        return Sample({"from": 2, "last": [-1] * 4, "head": None, "want": [], "events": [encode_event(e) for e in events]})

    def orphans(key, creator, k):
        return [make_event(key, creator, 1 + i, os.urandom(32), os.urandom(32), time.time_ns(), ()) for i in range(k)]

    ep, procs = _start_peers(tmp_path, "buf", 0)
    try:
        with zenoh.open(client_config([ep])) as s:
            p = LedgerPeer(PeerConfig("buf", (ep,), 0, LedgerMembership(4)), s, Keys("buf"))
            p._on_sync(sync(orphans(peer_key(99, 1), 1, 300)))          # signed with a key not member 1's
            assert p.gossip.buffer.waiting == [] and p.meter.malformed_by_key["events_refused"] == 300
            assert p.gossip.buffer.missing(p.hg) == []
            mine = orphans(peer_key(0, 2), 2, 10)                         # member 2's, parents lost
            p._on_sync(sync(mine))
            assert [e.hash for e in p.gossip.buffer.waiting] == [e.hash for e in mine]
            p._on_sync(sync(orphans(peer_key(0, 1), 1, 2300)))            # member 1 floods the buffer
            assert len(p.gossip.buffer.waiting) <= MAX_WAITING
            assert set(e.hash for e in mine) <= {e.hash for e in p.gossip.buffer.waiting}
            assert sum(e.creator == 1 for e in p.gossip.buffer.waiting) == MAX_WAITING // 4
            assert p.meter.malformed_by_key["events_refused"] == 300 and p.meter.errors.total == 0
            p.close()
    finally:
        stop_processes(procs)
