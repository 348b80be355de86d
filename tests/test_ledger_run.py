"""Done-when of layer 3: a swarm run with ledger peers orders critical decisions, stores
proofs of critical events (DHT + audit log), and its records verify offline."""

import json
import shutil

import pytest

from conftest import run_hfgat

pytestmark = pytest.mark.slow


def _run_beside(out, args, act) -> dict:
    """``hfgat run --out OUT ARGS`` in the background; once it started, ``act(session,
    keys)`` with a Zenoh session on its router; then the run's results (it must end with 0)."""
    import zenoh

    from conftest import run_acting
    from hfgat.keys import Keys
    from hfgat.zconf import client_config

    def on_router(out):
        state = json.loads((out / "run.json").read_text())
        with zenoh.open(client_config(state["routers"][:1])) as s:
            act(s, Keys(state["run"]))

    p, _, _, stderr = run_acting(out, args, on_router)
    assert p.returncode == 0, stderr
    return json.loads((out / "results.json").read_text())


def test_run_with_ledger_peers_logs_and_stores_verifiable_proofs(tmp_path):
    out = tmp_path / "run"
    # flying 10 m under the geofence ceiling, every UAV has critical events (geofence
    # approaches) whatever its avoidance does: the learned policy may make no reflexive
    # manoeuvre in a 14 s mission
    scenario = tmp_path / "near-ceiling.toml"
    scenario.write_text('scenario = "swap"\n[params]\naltitude = 50.0\n[world]\naltitude_cap_m = 60.0\n')
    r = run_hfgat("run", "--scenario", str(scenario), "--uavs", "10", "--ledger-peers", "5", "--clock", "lockstep",
                  "--duration", "14", "--seed", "3", "--quiet", "--no-figures", "--out", str(out), timeout=400)
    assert r.returncode == 0, r.stderr
    res = json.loads((out / "results.json").read_text())
    led = res["ledger"]
    ce = led["critical_events"]
    # a 14 s mission may order no decision (the regions' first model adoption comes at 10 s
    # of wall time): no order may conflict; ordering itself is the next tests' subject
    assert led["orders_consistent"] and led["dead_peers"] == []
    assert ce["proofs_received"] >= 1 and ce["proofs_rejected"] == 0
    # each peer logs the events it took in; none of them goes through consensus
    assert sum(ce["logged"]) == ce["proofs_received"]
    assert "log" not in led["ordered_by_kind"]
    assert ce["audit_records_stored"] == ce["proofs_received"]
    assert ce["record_delay_ms"]["n"] == ce["audit_records_stored"] and ce["sth_interval_s"] == 1.0
    assert all(3 * c >= 2 * 5 for c, n in zip(ce["cosigners"], ce["logged"]) if n)
    files = sorted((out / "ledger" / "audit").glob("*.json"))
    assert len(files) == ce["audit_records_stored"]

    lst = run_hfgat("audit", "list", str(out), timeout=60)
    assert lst.returncode == 0 and lst.stdout.count(" OK") == len(files)
    ok = run_hfgat("audit", "verify", "--key", files[0].stem[:12], "--run", str(out), timeout=60)
    assert ok.returncode == 0 and ok.stdout.startswith("OK") and "its registered key" in ok.stdout, ok.stdout + ok.stderr

    tampered = tmp_path / "tampered.json"
    d = json.loads(files[0].read_text())
    d["leaf_index"] = (d["leaf_index"] + 1) % max(d["tree_size"], 2)
    tampered.write_text(json.dumps(d))
    shutil.copy(out / "ledger" / "peers.json", tmp_path / "peers.json")
    bad = run_hfgat("audit", "verify", str(tampered), "--peers", str(tmp_path / "peers.json"), timeout=60)
    assert bad.returncode == 1 and "REJECTED" in bad.stdout and "not included" in bad.stdout

    err = run_hfgat("audit", "verify", "--key", "zz", "--run", str(out), timeout=60)
    assert err.returncode == 2 and len(err.stderr.strip().splitlines()) == 1


def test_when_the_coordinator_dies_the_ordered_decision_moves_the_role(tmp_path):
    from conftest import run_killing_uav

    out = tmp_path / "coord"
    # UAV 0 is region 0's coordinator
    p, _, _, stderr = run_killing_uav(out, 0, 3.0, "--scenario", "swap", "--uavs", "12", "--duration", "14",
                                      "--clock", "realtime", "--ledger-peers", "4", "--quiet")
    assert p.returncode == 0, stderr
    res = json.loads((out / "results.json").read_text())
    assert res["ledger"]["ordered_by_kind"].get("coordinator") == 1
    assert [(c["region"], c["uav"]) for c in res["coordinator_changes"]] == [(0, 1)]   # the world's radio
    servers = [json.loads(f.read_text()) for f in sorted((out / "regions").glob("region0.*.json"))]
    assert all(s["coordinator"] == 1 for s in servers)


def test_a_decision_its_region_did_not_sign_or_one_peer_alone_ordered_takes_no_effect(tmp_path):
    import time

    from hfgat.decisions import ordered_message, sign_decision, submit
    from hfgat.identity import peer_key, region_key

    def rogue(s, keys):
        # a rogue process wants UAV 3 quarantined and UAV 7 made region 0's coordinator:
        # one decision unsigned, one signed with a key that is not region 0's
        submit(s, keys, b"quarantine uav=3 region=0 by=region0.0", [0, 1])
        submit(s, keys, sign_decision(region_key(99, 0), keys.base, b"coordinator region=0 uav=7 was=0"), [2, 3])
        # ledger peer 0 turned Byzantine (its key, and the region's, from the run seed):
        # a decision signed by the region, in its ordered stream alone
        move = sign_decision(region_key(2, 0), keys.base, b"coordinator region=0 uav=6 was=0")
        s.put(keys.ledger_ordered(0), ordered_message(peer_key(2, 0), keys.base, 0, 0, move))
        time.sleep(1.0)

    out = tmp_path / "forged"
    res = _run_beside(out, ["--uavs", "12", "--duration", "10", "--clock", "realtime", "--ledger-peers", "4",
                            "--seed", "2", "--quiet"], rogue)
    # each went to two peers, and each peer refused it: never ordered (a Byzantine peer
    # could still put one into its events: the processes' own check is the unit tests')
    assert res["ledger"]["submissions_unauthorized"] == 4
    kinds = res["ledger"]["ordered_by_kind"]
    assert "quarantine" not in kinds and "coordinator" not in kinds, kinds
    servers = [json.loads(f.read_text()) for f in sorted((out / "regions").glob("region0.*.json"))]
    assert len(servers) == 2
    assert all(s["quarantine_effective"] == [] and s["coordinator"] == 0 for s in servers), servers
    assert all(s["ordered_copies"]["copies"] >= 1 for s in servers)      # the forged copy came, and was outvoted
    assert res["coordinator_changes"] == []


def test_a_run_with_a_forking_ledger_peer_detects_it_and_the_honest_orders_agree(tmp_path):
    import time

    from hfgat.decisions import sign_decision, submit
    from hfgat.identity import region_key

    def decide(s, keys):
        # a decision of region 0 (its key from the run seed), as its server would
        # propose one: the chain that orders it is where the forks show
        for k in range(3):
            submit(s, keys, sign_decision(region_key(3, 0), keys.base,
                                          f"adopt model version={90 + k} sha256=ab by=test".encode()), [k, k + 1])
            time.sleep(1.0)

    led = _run_beside(tmp_path / "fork", ["--uavs", "12", "--ledger-peers", "4", "--ledger-forkers", "1", "--clock",
                                          "realtime", "--duration", "10", "--seed", "3", "--quiet"], decide)["ledger"]
    assert led["forking_peers"] == [3]
    assert led["forkers_detected_by"] == {"3": [0, 1, 2]}
    assert led["orders_agree"] and min(led["ordered_events"][:3]) > 0
    assert led["ordered_by_kind"].get("adopt", 0) >= 3       # the decisions still went through
