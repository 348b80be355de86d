"""Integration: real `hfgat run` processes (routers, world, one process per UAV) over Zenoh.
(Stopping a run with SIGINT or SIGTERM, and killing its launcher: tests/test_shutdown.py.)"""

import json
import os
import signal
import time

import numpy as np
import pytest

from conftest import alive, run_hfgat, run_killing_uav, start_background, wait_for, wait_started

pytestmark = pytest.mark.slow


def results(out):
    return json.loads((out / "results.json").read_text())


def all_pids(out):
    p = json.loads((out / "pids.json").read_text())
    return [p["launcher"], p["forkserver"], *p["routers"], *p["world"], *p["regions"].values(), *p["uavs"].values()]


def test_swap_with_avoidance_has_no_collision_and_every_uav_arrives(tmp_path):
    out = tmp_path / "avoid"
    r = run_hfgat("run", "--scenario", "swap", "--uavs", "10", "--duration", "25", "--clock", "lockstep",
                  "--seed", "1", "--out", str(out), "--no-figures")
    assert r.returncode == 0, r.stderr
    res = results(out)
    assert res["collision_rate"] == 0.0
    assert res["success_rate"] == 1.0
    pids = [u["pid"] for u in res["uavs"]]
    assert len(set(pids)) == 10 and os.getpid() not in pids
    assert all(u["pss_mb"] and u["pss_mb"] > 1 for u in res["uavs"])
    assert res["decision_latency_ms"]["end_to_end"]["n"] > 0
    assert res["malformed_messages"]["total"] == 0
    assert res["processes_killed_at_stop"] == [] and {"uav", "router"} <= set(res["stop_seconds"])
    assert (out / "trajectory.npz").exists()


def test_goal_seeking_only_collides(tmp_path):
    out = tmp_path / "noavoid"
    r = run_hfgat("run", "--scenario", "swap", "--uavs", "10", "--duration", "25", "--clock", "lockstep",
                  "--seed", "1", "--no-avoid", "--out", str(out), "--no-figures")
    assert r.returncode == 0, r.stderr
    assert results(out)["collision_rate"] > 0


def test_two_lockstep_runs_with_one_seed_have_identical_trajectories(tmp_path):
    trajs = []
    for k in range(2):
        out = tmp_path / f"det{k}"
        # federated learning is asynchronous on the wall clock (model versions depend on
        # arrival order), so bitwise reproducibility holds for the swarm without it
        r = run_hfgat("run", "--scenario", "crossing", "--uavs", "8", "--duration", "8", "--seed", "5",
                      "--out", str(out), "--no-figures", "--quiet", "--no-fl")
        assert r.returncode == 0, r.stderr
        trajs.append(np.load(out / "trajectory.npz")["positions"])
    assert trajs[0].shape[0] > 50
    np.testing.assert_array_equal(trajs[0], trajs[1])
    other = tmp_path / "det-other"
    assert run_hfgat("run", "--scenario", "crossing", "--uavs", "8", "--duration", "8", "--seed", "6",
                     "--out", str(other), "--no-figures", "--quiet", "--no-fl").returncode == 0
    assert not np.array_equal(np.load(other / "trajectory.npz")["positions"][:40], trajs[0][:40])


def test_a_killed_uav_is_reported_and_the_run_completes(tmp_path):
    out = tmp_path / "kill"
    p, victim, _, stderr = run_killing_uav(out, 3, 2.0, "--scenario", "swap", "--uavs", "8", "--duration", "8",
                                           "--clock", "realtime", timeout=90)
    assert p.returncode == 0, stderr
    assert "UAV 3" in stderr and "died" in stderr
    res = results(out)
    deaths = res["process_deaths"]
    assert [d["uav"] for d in deaths] == [3] and deaths[0]["pid"] == victim and "SIGKILL" in deaths[0]["exit"]
    u3 = res["uavs"][3]
    assert u3["process_died"] and not u3["process_alive_at_end"]
    assert sum(u["process_alive_at_end"] for u in res["uavs"]) == 7
    assert not any(alive(pid) for pid in all_pids(out))


def test_malformed_and_foreign_messages_are_dropped_and_counted(tmp_path):
    import zenoh

    from hfgat import wire
    from hfgat.keys import Keys
    from hfgat.zconf import client_config

    out = tmp_path / "malformed"
    p = start_background(out, "--scenario", "swap", "--uavs", "6", "--duration", "6", "--clock", "realtime")
    try:
        wait_started(p, out)
        run = json.loads((out / "run.json").read_text())
        keys = Keys(run["run"])
        with zenoh.open(client_config(run["routers"][:1])) as s:
            # a fresh session drops what it puts until it has heard of the subscriber
            # (seen on a loaded machine: 3 of the 5 reached agent 0)
            to_agent = s.declare_publisher(keys.obs(0))
            to_world = s.declare_publisher(keys.act(1))
            wait_for(lambda: to_agent.matching_status and to_world.matching_status, 20,
                     "the subscribers of agent 0 and of the world to be known")
            for _ in range(5):
                to_agent.put(b"\x00not msgpack")                   # to agent 0
                to_world.put(b"\xc1")                             # to the world
                s.put(keys.act(2), wire.encode(wire.Start("x", (1,))))   # foreign kind on the act key
                s.put(keys.act(4), wire.encode(wire.Action("x", 1, 3, (0.0, 0.0, 0.0), 0.1)))  # wrong UAV
                time.sleep(0.05)
            s.put(keys.base + "/world/act/notanumber", b"zz")
        stdout, stderr = p.communicate(timeout=90)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 0, stderr
    res = results(out)
    m = res["malformed_messages"]
    assert m["agents"] == 5
    assert m["world"] == 16
    assert res["process_deaths"] == []
    assert all(u["process_alive_at_end"] for u in res["uavs"])


@pytest.mark.parametrize("args,match", [
    (["--uavs", "-3"], "uavs"),
    (["--scenario", "nosuch"], "unknown scenario"),
    (["--clock", "sometimes"], "invalid choice"),
    (["--duration", "abc"], "invalid float"),
    (["--fl-pos-weight", "0"], "--fl-pos-weight"),
    (["--fl-experience", "8"], "--fl-experience"),
    (["--ledger-peers", "4", "--ledger-forkers", "2"], "--ledger-forkers"),
    (["--ledger-peers", "4", "--ledger-sth-interval", "0"], "--ledger-sth-interval"),
])
def test_bad_command_lines_exit_2_with_one_line(args, match):
    r = run_hfgat("run", *args, timeout=60)
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and match in lines[0], r.stderr


@pytest.mark.parametrize("args,match", [
    (["ledger-audit", "--peers", "3,7"], "--peers each 4-10"),
    (["consensus", "--repeats", "0"], "bench consensus: expected"),
    (["consensus", "--cpus", "0"], "--cpus each 1-"),
    (["consensus", "--cpus", "1,x"], "--cpus: expected comma-separated"),
    (["ledger-audit", "--peers", "4,x"], "--peers: expected comma-separated"),
    (["ledger-audit", "--sth-intervals", "1,x"], "--sth-intervals: expected comma-separated numbers"),
    (["ledger-audit", "--sth-intervals", "0,1", "--peers", "7"], "intervals each more than 0"),
    (["ledger-audit", "--sth-intervals", "1,2"], "expected one --peers count"),
    (["privacy", "--etas", "0.2,y"], "--etas: expected comma-separated numbers"),
    (["federated", "--privacy-seeds", "1..5"], "--privacy-seeds: expected comma-separated"),
    (["avoidance", "--seeds", "1,a"], "--seeds: expected comma-separated"),
    (["privacy", "--objective", "accuracy"], "--objective"),
])
def test_bad_bench_command_lines_exit_2_with_one_line(args, match, tmp_path):
    r = run_hfgat("bench", *args, "--out", str(tmp_path), timeout=60)
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and match in lines[0], r.stderr
    assert not any(tmp_path.iterdir())          # nothing ran
