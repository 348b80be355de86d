"""A swarm of per-role processes (issue 20): ``hfgat enroll``, then ``hfgat router``,
``world``, ``uav`` and ``region``, each started on its own as it would be on its own host,
over mutual TLS with the routers' access control. The world starts once the enrolled
UAVs are live (one joins late), and every process ends by itself when the mission does.
"""

import json
import subprocess
import time

import pytest

from conftest import ROOT, hfgat_cmd, wait_for

pytestmark = pytest.mark.slow


def _start(log, *args):
    return subprocess.Popen(hfgat_cmd(*args), cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)


def _enrol_and_route(tmp_path, run, *enrol):
    """Enrol a deployment and start its router: (identities, endpoint, log, router)."""
    from hfgat.zconf import free_port, wait_port

    dep = tmp_path / "dep"
    r = subprocess.run(hfgat_cmd("enroll", "--run", run, *enrol, "--out", str(dep)), cwd=ROOT, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    port = free_port()
    ep = f"tls/127.0.0.1:{port}"
    log = open(tmp_path / "processes.log", "wb")
    router = _start(log, "router", "--listen", ep, "--identity", str(dep / "router-0"))
    wait_port("127.0.0.1", port, 20)
    return dep, ep, log, router


def test_per_role_processes_fly_a_mission_and_end_with_it(tmp_path):
    from hfgat.proc import stop_processes

    out = tmp_path / "out"
    dep, ep, log, router = _enrol_and_route(tmp_path, "edge", "--uavs", "6", "--regions", "1")
    procs = []
    try:
        common = ["--connect", ep, "--scenario", "crossing"]
        world = _start(log, "world", *common, "--identity", str(dep / "world"), "--duration", "15",
                       "--out", str(out / "world"), "--wait-s", "90")
        procs = [_start(log, "region", *common, "--region", "0", "--index", str(k), "--identity",
                        str(dep / f"region-0-{k}"), "--out", str(out / "regions")) for k in (0, 1)]
        procs += [_start(log, "uav", *common, "--id", str(i), "--identity", str(dep / f"uav-{i}")) for i in range(5)]
        time.sleep(3.0)                 # UAV 5 joins a world that is already waiting
        procs.append(_start(log, "uav", *common, "--id", "5", "--identity", str(dep / "uav-5")))
        assert world.wait(240) == 0
        wait_for(lambda: all(p.poll() is not None for p in procs), 30, "every UAV and server to end with the mission")
        assert [p.returncode for p in procs] == [0] * len(procs)
    finally:
        stop_processes([router, *procs])
        log.close()
    res = json.loads((out / "world" / "world_results.json").read_text())
    assert res["end_reason"] == "duration" and res["collision_rate"] == 0.0
    assert res["observations_answered"] == res["observations_published"] == 6 * res["ticks"]
    assert "starting with 6 of 6 UAVs" in (tmp_path / "processes.log").read_text()
    server = json.loads((out / "regions" / "region0.0.json").read_text())
    assert sum(server["accepted"].values()) > 0          # the UAVs' model updates reached their server
    # the world gathered every process's report into one results.json, as hfgat run writes
    res = json.loads((out / "world" / "results.json").read_text())
    assert res["reports"]["received"] == res["reports"]["members_seen_live"] == 8 and res["reports"]["missing"] == []
    assert res["reports"]["malformed"] == 0 and res["process_deaths"] == []
    assert res["collision_rate"] == 0.0 and res["stack"] == "hfgat" and res["distinct_uav_pids"] == 6
    assert all(u["pid"] and u["pss_mb"] > 0 for u in res["uavs"]) and res["cpu_seconds"]["uav"] > 0
    assert res["memory"]["other_pss_mb"]["region"] > 0 and res["uav_cpu_ms_per_decision"] > 0
    region = res["federated"]["regions"][0]
    assert region["region"] == 0 and sum(u["accepted"] for u in region["per_uav"]) > 0
    assert json.loads((out / "world" / "regions" / "region0.0.json").read_text())["accepted"] == server["accepted"]
    assert sorted(sum(res["hosts"].values(), [])) == sorted([f"uav-{i}" for i in range(6)] + ["region-0-0",
                                                                                              "region-0-1"])


def test_only_the_operator_stops_a_deployments_mission(tmp_path):
    """``hfgat stop`` with the operator's identity ends a long mission early (the world
    writes its results and its done ends the UAVs); the same stop from a UAV's identity is
    refused at the router and the mission goes on."""
    from hfgat.proc import stop_processes

    out = tmp_path / "out"
    dep, ep, log, router = _enrol_and_route(tmp_path, "stoprun", "--uavs", "2", "--regions", "1",
                                            "--ledger-peers", "4")
    procs = []
    try:
        common = ["--connect", ep, "--scenario", "urban"]      # 1 km legs: far longer than the test
        world = _start(log, "world", *common, "--identity", str(dep / "world"), "--duration", "600", "--clock",
                       "realtime", "--out", str(out), "--wait-s", "90")
        procs = [_start(log, "ledger-peer", "--connect", ep, "--index", str(i), "--identity", str(dep / f"ledger-{i}"),
                        "--out", str(tmp_path / f"peer-{i}")) for i in range(4)]
        procs += [_start(log, "region", *common, "--region", "0", "--index", str(k), "--identity",
                         str(dep / f"region-0-{k}"), "--out", str(tmp_path / "regions"), "--no-fl") for k in (0, 1)]
        procs += [_start(log, "uav", *common, "--id", str(i), "--identity", str(dep / f"uav-{i}"), "--no-fl")
                  for i in range(2)]
        wait_for(lambda: "starting with 2 of 2" in (tmp_path / "processes.log").read_text(), 120, "the mission")
        _forged_stop(dep, ep)
        time.sleep(2.0)
        assert world.poll() is None
        stop = subprocess.run(hfgat_cmd("stop", "--connect", ep, "--identity", str(dep / "operator")), cwd=ROOT,
                              capture_output=True, text=True, timeout=60)
        assert stop.returncode == 0, stop.stdout + stop.stderr
        assert world.wait(60) == 0
        wait_for(lambda: all(p.poll() is not None for p in procs), 30, "the UAVs and peers to end with the mission")
        assert [p.returncode for p in procs] == [0] * len(procs)
    finally:
        stop_processes([router, world, *procs] if procs else [router])
        log.close()
    res = json.loads((out / "world_results.json").read_text())
    assert res["end_reason"] == "stopped" and res["sim_time_s"] < 300
    assert "the operator stopped the mission" in (tmp_path / "processes.log").read_text()
    # the peers ended on the world's done too, and their reports made the ledger section
    res = json.loads((out / "results.json").read_text())
    assert res["reports"]["received"] == 8 and res["reports"]["missing"] == []
    assert res["ledger"]["peers_reporting"] == [0, 1, 2, 3] and res["ledger"]["dead_peers"] == []
    assert res["ledger"]["callback_errors"] == 0 and res["malformed_messages"]["ledger_peers"] == 0


def _forged_stop(dep, ep):
    """A stop signed with the operator's key, but put by UAV 0's session: the router's
    access control refuses it (a UAV may not send on ctl/stop)."""
    import zenoh

    from hfgat import wire
    from hfgat.keys import Keys
    from hfgat.pki import load_identity
    from hfgat.zconf import client_config

    keys = Keys("stoprun")
    msg = wire.encode(wire.Done("operator", "stopped", ""), load_identity(dep / "operator").control_key())
    with zenoh.open(client_config([ep], load_identity(dep / "uav-0"))) as s:
        pub = s.declare_publisher(keys.ctl_stop)
        time.sleep(0.5)
        pub.put(msg)
        s.put(keys.ctl_stop, msg)
        time.sleep(0.3)
