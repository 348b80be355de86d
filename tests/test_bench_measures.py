"""The benchmarks' kernel-side measures, checked against real sockets."""

import shutil
import socket
import time

import numpy as np
import pytest

from hfgat.bench.harness import tcp_bytes_at_port


@pytest.mark.skipif(shutil.which("ss") is None, reason="needs ss (iproute2)")
def test_router_side_tcp_bytes_count_what_crossed_the_listening_port():
    srv = socket.create_server(("127.0.0.1", 0))
    port = srv.getsockname()[1]
    cli = socket.create_connection(("127.0.0.1", port))
    conn, _ = srv.accept()
    try:
        assert tcp_bytes_at_port(port) == (0, 0)
        cli.sendall(b"x" * 10000)
        conn.sendall(b"y" * 3000)
        got = b""
        while len(got) < 3000:
            got += cli.recv(4096)
        end = time.monotonic() + 2.0
        while tcp_bytes_at_port(port) != (10000, 3000) and time.monotonic() < end:
            time.sleep(0.02)
        # received by the listening side, sent by it; the client's own socket is not counted
        assert tcp_bytes_at_port(port) == (10000, 3000)
    finally:
        for s in (conn, cli, srv):
            s.close()


def test_seed_lists_in_titles_collapse_consecutive_runs():
    from hfgat.bench.federated import _seed_list

    assert _seed_list(range(1, 16)) == "1-15"
    assert _seed_list([10, 1, 6, 7, 8, 9]) == "1, 6-10"
    assert _seed_list([1, 2, 4]) == "1, 2, 4"


def test_host_cpu_shares_are_idle_and_steal_over_the_interval():
    from hfgat.bench.harness import host_cpu, host_shares

    a = [100, 0, 50, 800, 0, 0, 10, 40, 0, 0]
    b = [300, 0, 100, 1400, 0, 0, 20, 80, 0, 0]          # 900 jiffies: 600 idle, 40 stolen
    assert host_shares(a, b) == {"idle_percent": round(100 * 600 / 900, 2), "steal_percent": round(100 * 40 / 900, 2)}
    assert host_shares(b, a) == {} and host_shares(None, b) == {} and host_shares(a[:4], b[:4]) == {}
    now = host_cpu()
    assert now is None or (len(now) >= 8 and all(x >= 0 for x in now))


def test_results_say_when_and_from_what_code_they_were_written():
    from conftest import ROOT
    from hfgat.bench.harness import provenance

    p = provenance()
    assert p["written_utc"].endswith("+00:00") and p["cpus"] >= 1 and p["python"].startswith("3.")
    if (ROOT / ".git").exists():
        assert len(p["git_commit"]) == 40 and isinstance(p["uncommitted_changes"], bool)
    else:
        assert p["git_commit"] is None


@pytest.mark.skipif(shutil.which("git") is None, reason="needs git")
def test_a_checkout_counts_as_changed_for_its_code_and_not_for_result_files(tmp_path):
    import subprocess

    from hfgat.bench.harness import provenance

    def git(*a):
        subprocess.run(["git", "-c", "user.email=t@example.org", "-c", "user.name=t", *a], cwd=tmp_path,
                       check=True, capture_output=True)

    git("init", "-q")
    (tmp_path / "bench" / "results").mkdir(parents=True)
    (tmp_path / "code.py").write_text("x = 1\n")
    (tmp_path / "bench" / "results" / "r.json").write_text("{}")
    git("add", "-A")
    git("commit", "-qm", "c")
    assert provenance(tmp_path)["uncommitted_changes"] is False
    (tmp_path / "bench" / "results" / "r.json").write_text('{"new": 1}')     # a benchmark wrote its results
    assert provenance(tmp_path)["uncommitted_changes"] is False
    (tmp_path / "code.py").write_text("x = 2\n")
    p = provenance(tmp_path)
    assert p["uncommitted_changes"] is True and len(p["git_commit"]) == 40


@pytest.mark.skipif(not hasattr(__import__("os"), "sched_setaffinity"), reason="needs CPU affinity (Linux)")
def test_pinning_reaches_the_processes_started_inside_and_is_undone():
    import os
    import subprocess
    import sys

    from hfgat.bench.harness import OnCores, usable_cpus

    before = os.sched_getaffinity(0)
    with OnCores(1):
        assert len(os.sched_getaffinity(0)) == 1
        child = subprocess.run([sys.executable, "-c", "import os; print(len(os.sched_getaffinity(0)))"],
                               capture_output=True, text=True, check=True)
        assert child.stdout.strip() == "1"
    assert os.sched_getaffinity(0) == before and usable_cpus() == len(before)
    with OnCores(None):
        assert os.sched_getaffinity(0) == before


def test_the_audit_bytes_floor_counts_whole_records_at_every_peer():
    from hfgat.bench.audit import _audit_bytes_floor, _audit_submissions

    subs = _audit_submissions(8)
    four, seven = _audit_bytes_floor(subs, 4), _audit_bytes_floor(subs, 7)
    for n, f in ((4, four), (7, seven)):
        # a stored record holds the submission's proofs and signature plus its place in the log
        assert f["stored_record_bytes"] > f["submission_bytes"] > 1000
        assert f["bytes_per_event"] == round((n + 1) * f["submission_bytes"], 1)
        assert f["this_design_bytes_per_event"] == round(2 * f["submission_bytes"] + n * f["stored_record_bytes"], 1)
        assert f["this_design_bytes_per_event"] > f["bytes_per_event"]
        assert f["cosigners"] == {4: 3, 7: 5}[n]
    # three more peers: three more copies of a record, a little bigger (two more co-signatures)
    assert seven["this_design_bytes_per_event"] - four["this_design_bytes_per_event"] > 3 * four["stored_record_bytes"]


def _children(pid: int) -> set[int]:
    import os

    out = set()
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    if int(f.read().rsplit(")", 1)[1].split()[1]) == pid:
                        out.add(int(d))
            except OSError:
                pass
    return out


@pytest.mark.parametrize("parent_is_spawner", [True, False])
def test_a_child_whose_spawner_died_before_it_asked_for_the_parent_death_signal_stops(parent_is_spawner):
    import os
    import subprocess
    import sys

    from hfgat.proc import PARENT_ENV, child_env

    code = ("import os, time; from hfgat.proc import PARENT_ENV, die_with_parent; die_with_parent(); "
            "print(PARENT_ENV in os.environ, flush=True); time.sleep(0.2)")
    env = child_env() if parent_is_spawner else {**os.environ, PARENT_ENV: "1"}   # not its parent: gone
    p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=30)
    if parent_is_spawner:
        assert p.returncode == 0 and p.stdout.strip() == "False"    # running, and the variable not passed on
    else:
        assert p.returncode == -15 and p.stdout == ""               # SIGTERM to itself at once


def test_a_benchmark_stopped_with_sigterm_leaves_no_process(tmp_path):
    import signal
    import subprocess

    from conftest import ROOT, alive, hfgat_cmd, wait_for

    p = subprocess.Popen(hfgat_cmd("bench", "consensus", "--repeats", "1", "--transactions", "5000", "--out",
                                   str(tmp_path)), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, start_new_session=True)
    try:
        kids = wait_for(lambda: (lambda k: k if len(k) >= 8 else None)(_children(p.pid)), 90,
                        "the router and 7 ledger peers")
        time.sleep(1.0)
        kids |= _children(p.pid)
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=60)
        assert p.returncode == 130, err
        wait_for(lambda: not any(alive(k) for k in kids), 20, "every child gone")
        assert not any(tmp_path.iterdir())        # no result written for an interrupted run
    finally:
        if p.poll() is None:
            import os
            os.killpg(p.pid, signal.SIGKILL)


def test_stop_handlers_survive_a_flood_of_signals_and_the_process_ends_cleanly():
    """A handler that set the stop event itself re-entered on every signal that came while
    it ran (RecursionError, or a hang inside the event's lock); the relay's does not."""
    import os
    import signal
    import subprocess
    import sys

    from conftest import ROOT

    code = ("import time\nfrom hfgat.proc import install_stop_handlers\nstop = install_stop_handlers()\n"
            "print('ready', flush=True)\nend = None\n"
            "while end is None or time.monotonic() < end:\n    stop.wait(0.0002)\n"
            "    if end is None and stop.is_set():\n        end = time.monotonic() + 1.5\n"
            "print('stopped', flush=True)\n")
    for _ in range(3):
        p = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
        assert p.stdout.readline().strip() == "ready"
        t = time.monotonic()
        while time.monotonic() - t < 0.5 and p.poll() is None:     # over before the child ends
            os.kill(p.pid, signal.SIGTERM)
            time.sleep(0.00005)
        out, err = p.communicate(timeout=20)
        assert p.returncode == 0 and out.strip() == "stopped" and err == "", err[-2000:]


def test_an_inbox_wait_returns_by_its_deadline_when_a_signal_handler_runs_past_it():
    """A UAV sent SIGTERM at the end of a mission sometimes never stopped (killed after the
    8 s grace, 1 run in 20 here): on CPython 3.11, ``SimpleQueue.get(timeout=0.2)``
    interrupted by a signal whose handling ended past the deadline retried with a negative
    timeout, which waits forever, and the world had stopped sending. The handler here
    stands for a main thread that got the GIL back late."""
    import subprocess
    import sys

    from conftest import ROOT

    code = ("import queue, signal, time\nfrom hfgat.proc import inbox\nq = inbox()\n"
            "signal.signal(signal.SIGALRM, lambda s, f: time.sleep(0.3))\n"
            "signal.setitimer(signal.ITIMER_REAL, 0.1)\nt = time.monotonic()\n"
            "try:\n    q.get(timeout=0.2)\nexcept queue.Empty:\n    print(round(time.monotonic() - t, 2))\n")
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=20)
    assert p.returncode == 0 and p.stderr == "", p.stderr[-2000:]
    assert 0.3 <= float(p.stdout) < 5.0


def test_no_receive_loop_waits_on_a_simple_queue():
    """Every inbox comes from ``hfgat.proc.inbox`` (see the test above): a
    ``queue.SimpleQueue`` anywhere in the project's code is the hang coming back."""
    from conftest import ROOT

    offenders = [str(p.relative_to(ROOT)) for d in ("agents", "hfgat", "sim_world", "regional_server", "ledger",
                                                    "compliance", "deploy")
                 for p in (ROOT / d).rglob("*.py") if "SimpleQueue(" in p.read_text()]
    assert offenders == []


def test_a_process_whose_main_thread_never_polls_the_stop_event_ends_after_the_grace_period():
    """A world stuck in one long computation (a scenario of a million physics steps per
    decision, say) never looked at its stop event: orphaned when its launcher died, it
    ran on for good. The stop handler now ends it ``grace_s`` after the signal."""
    import os
    import signal
    import subprocess
    import sys

    from conftest import ROOT

    code = ("from hfgat.proc import install_stop_handlers\nstop = install_stop_handlers(grace_s=1.0)\n"
            "print('ready', flush=True)\nx = 0\nwhile True:\n    x += 1\n")
    p = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "ready"
        t = time.monotonic()
        os.kill(p.pid, signal.SIGTERM)
        p.wait(timeout=15)
        assert p.returncode == 143 and 0.9 < time.monotonic() - t < 10
    finally:
        if p.poll() is None:
            p.kill()


def test_a_mission_benchmark_stopped_with_sigterm_says_interrupted_and_writes_nothing(tmp_path):
    """bench policy read the results of a mission that SIGTERM had stopped (KeyError 'uavs',
    a traceback); it now stops as an interrupted command does (exit 130, one line)."""
    import signal
    import subprocess

    from conftest import ROOT, alive, hfgat_cmd, wait_for

    p = subprocess.Popen(hfgat_cmd("bench", "policy", "--cells", "swap:6", "--stacks", "geometric", "--seeds", "1,2",
                                   "--out", str(tmp_path)), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, start_new_session=True)
    try:
        kids = wait_for(lambda: (lambda k: k if len(k) >= 4 else None)(_children(p.pid)), 90, "the run's processes")
        time.sleep(1.0)
        kids |= _children(p.pid)
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=60)
        assert p.returncode == 130 and "Traceback" not in err, err
        assert err.strip().splitlines()[-1] == "hfgat: interrupted", err
        wait_for(lambda: not any(alive(k) for k in kids), 20, "every child gone")
        assert not (tmp_path / "policy.json").exists()
    finally:
        if p.poll() is None:
            import os
            os.killpg(p.pid, signal.SIGKILL)


def test_bigger_cells_get_missions_long_enough_for_their_longer_trips():
    """A 100-UAV swap's UAVs start 255 m from their goals at 6 m/s: its file's 30 s left
    none a way to arrive. Up to 30 UAVs a cell keeps the file's duration."""
    from hfgat.bench.policy import cell_duration

    assert cell_duration("swap", 30, 901) == 30.0 and cell_duration("crossing", 20, 901) == 40.0
    assert cell_duration("swap", 50, 901) == 50.0
    for scenario, cruise in (("swap", 6.0), ("crossing", 8.0)):
        from sim_world import spec as world_spec

        sc = world_spec.load(scenario, {"uavs": 100, "seed": 901}).build()
        longest = np.linalg.norm(sc.goals - sc.starts, axis=1).max()
        assert cell_duration(scenario, 100, 901) > longest / cruise


def _mission(times, n=4):
    """The results.json fields bench policy reads, for UAVs with these times to goal
    (None: did not arrive)."""
    uavs = [{"id": i, "collided": False, "success": t is not None, "reached_goal": t is not None, "time_to_goal_s": t}
            for i, t in enumerate(times)]
    return {"uavs": uavs, "collision_rate": 0.0, "success_rate": sum(t is not None for t in times) / n,
            "decision_latency_ms": {"layers_1_and_2": {"p95": 1.0}}, "duration_s": 30.0, "sim_time_s": 30.0,
            "wall_s": 1.0}


def test_time_to_goal_is_also_compared_on_the_trips_both_stacks_completed(tmp_path):
    """A stack that loses its long trips has the lower mean over its own arrivals; on the
    trips both completed it is the slower. --summarize-only rebuilds policy.json from the
    runs' files and says what is missing before reading any."""
    import json

    from hfgat.bench.policy import policy
    from hfgat.errors import ConfigError

    runs = tmp_path / "policy-runs"
    for seed, (hf, geo) in {1: ([10.0, 20.0, 40.0, 80.0], [9.0, 19.0, None, None]),
                            2: ([10.0, 20.0, 40.0, None], [9.5, 19.5, 39.0, None])}.items():
        for stack, times in (("hfgat", hf), ("geometric", geo)):
            (runs / f"swap-4-{stack}-s{seed}").mkdir(parents=True)
            (runs / f"swap-4-{stack}-s{seed}" / "results.json").write_text(json.dumps(_mission(times)))
    doc = policy(str(tmp_path), (("swap", 4),), ("hfgat", "geometric"), (1, 2), summarize_only=True)
    s = doc["summary"]
    assert s["swap-4-hfgat"]["mean_time_to_goal_s"]["mean"] > s["swap-4-geometric"]["mean_time_to_goal_s"]["mean"] * 1.5
    paired = s["swap-4-geometric"]["hfgat_time_on_common_arrivals"]
    assert paired["trips"] == 5 and paired["mean_s"] == [20.0, 19.2] and paired["no_worse"] is False
    assert paired["relative_difference"]["mean"] == pytest.approx(((15 / 14 - 1) + (70 / 68 - 1)) / 2, abs=1e-4)
    assert doc["targets"]["swap-4_time_on_common_arrivals_no_worse_than_geometric"] is False
    assert json.loads((tmp_path / "policy.json").read_text())["summary"] == json.loads(json.dumps(s))
    with pytest.raises(ConfigError, match="missing 1, e.g. swap-4-geometric-s3"):
        policy(str(tmp_path), (("swap", 4),), ("geometric",), (1, 3), summarize_only=True)


def test_a_policy_json_rebuilt_from_runs_of_several_sessions_says_what_flew_each_run(tmp_path):
    """Runs flown by the bench carry their code's commit and checkpoint's sha256; a run
    without them is attributed to the earlier policy.json of the same cells, stacks and
    seeds, and said unknown when there is none."""
    import json

    from hfgat.bench.policy import policy, write_run_provenance

    runs = tmp_path / "policy-runs"
    ck = tmp_path / "model.pt"
    for seed in (1, 2):
        for stack in ("hfgat", "geometric"):
            d = runs / f"swap-4-{stack}-s{seed}"
            d.mkdir(parents=True)
            (d / "results.json").write_text(json.dumps(_mission([10.0, 20.0, 30.0, 40.0])))
            if stack == "hfgat":
                ck.write_bytes(f"weights {seed}".encode())
                write_run_provenance(d, ck)
    doc = policy(str(tmp_path), (("swap", 4),), ("hfgat", "geometric"), (1, 2), summarize_only=True)
    by = {tuple(e["runs"]): e for e in doc["runs_provenance"]}
    import hashlib

    assert by[("swap-4-hfgat-s1",)]["checkpoint_sha256"] == hashlib.sha256(b"weights 1").hexdigest()
    assert by[("swap-4-hfgat-s2",)]["checkpoint_sha256"] == hashlib.sha256(b"weights 2").hexdigest()
    assert by[("swap-4-hfgat-s1",)]["git_commit"] == doc["provenance"]["git_commit"]
    assert by[("swap-4-geometric-s1", "swap-4-geometric-s2")]["flown_by"] == "unknown (no earlier policy.json)"
    # rebuilt again: the geometric runs are now the earlier policy.json's, which was rebuilt
    again = policy(str(tmp_path), (("swap", 4),), ("hfgat", "geometric"), (1, 2), summarize_only=True)
    assert sorted(again["runs_provenance"], key=str) == sorted(doc["runs_provenance"], key=str)


def _approach(n_static=18, speed=10.0, dt=0.1, ticks=101):
    """UAV 0 hovers at the origin, UAVs 1..n_static hover 5, 6, ... m from it, and the last
    UAV comes at it along x from 100 m at ``speed``, reaching it at tick 100."""
    traj = np.zeros((ticks, n_static + 2, 3))
    traj[:, 1:n_static + 1, 1] = 5.0 + np.arange(n_static)
    traj[:, -1, 0] = 100.0 - speed * dt * np.arange(ticks)
    return traj


def test_a_collisions_warning_is_how_long_the_uav_it_hit_was_within_its_radios_nearest():
    """The radio delivers a receiver's 16 nearest senders: with 18 UAVs hovering 5-22 m
    away, the one coming at 10 m/s joins them at 20 m, 2 s before contact. A radio that
    delivers every sender gives the whole approach; a building or ground event has none."""
    from hfgat.metrics import collision_warnings, dodge_time_s

    traj = _approach()
    ev = [{"t": 10.0, "uav": 0, "with": "uav", "other": 19}, {"t": 3.0, "uav": 5, "with": "obstacle"}]
    w = collision_warnings(traj, ev, 0.1, 16, 1000.0, 12, 60.0)
    assert len(w) == 1 and w[0]["uav"] == 0 and w[0]["other"] == 19
    assert w[0]["warning_s"] == pytest.approx(2.0) and w[0]["distance_at_warning_m"] == pytest.approx(20.0)
    assert w[0]["closing_m_s"] == pytest.approx(10.0)
    assert collision_warnings(traj, ev[:1], 0.1, 100, 1000.0, 12, 60.0)[0]["warning_s"] == pytest.approx(10.0)
    # the sensor alone (12 nearest within 60 m) finds it at 16 m
    assert collision_warnings(traj, ev[:1], 0.1, 1, 1000.0, 12, 60.0)[0]["warning_s"] == pytest.approx(1.6)
    assert dodge_time_s(1.0, 6.87, 0.1) == pytest.approx(0.1 + (1.0 / 6.87) ** 0.5)


def test_the_policy_bench_pools_its_cells_collision_warnings_from_the_runs_trajectories(tmp_path):
    """--summarize-only reads each run's trajectory for its collisions' warning times and
    counts those shorter than the dodge time."""
    import json

    from hfgat.bench.policy import policy

    spec = {"world": {"decision_hz": 10.0, "uav_radius": 0.5},
            "radio": {"max_neighbours": 16, "range_m": 1000.0}, "sensors": {"max_detections": 12, "range_m": 60.0}}
    for seed, speed in ((1, 10.0), (2, 100.0)):
        traj = _approach(speed=speed) if seed == 1 else _approach(speed=speed, ticks=11)
        res = _mission([10.0] * 20, n=20) | {"spec": spec, "collision": {"events": [
            {"t": 10.0 if seed == 1 else 1.0, "uav": 0, "with": "uav", "other": 19}]}}
        d = tmp_path / "policy-runs" / f"swap-20-hfgat-s{seed}"
        d.mkdir(parents=True)
        (d / "results.json").write_text(json.dumps(res))
        np.savez(d / "trajectory.npz", positions=traj)
    doc = policy(str(tmp_path), (("swap", 20),), ("hfgat",), (1, 2), summarize_only=True)
    w = doc["summary"]["swap-20-hfgat"]["collision_warning_s"]
    # at 100 m/s it joins the 16 nearest 0.2 s before contact: below the dodge time
    assert w["events"] == 2 and w["max"] == pytest.approx(2.0) and w["below_dodge_time"] == 1
    assert w["dodge_time_s"] == pytest.approx(0.482, abs=1e-3)


def test_a_weight_sweeps_cell_flies_each_seed_as_long_as_bench_policy_flies_it(tmp_path, monkeypatch):
    """--cells gives no duration: each seed's mission is its own cell_duration (a swap 100
    is 99.4 s on seed 32 and 99.5 s on seed 33), not the first seed's for all."""
    from hfgat.bench import weight
    from hfgat.bench.policy import cell_duration

    flown = []

    def fake_fly(scenario, n, duration, seed, configure):   # noqa: ARG001
        flown.append((seed, duration))
        return [{"collided": False, "success": True, "time_to_goal_s": 40.0}]

    monkeypatch.setattr(weight, "fly", fake_fly)
    doc = weight.weight_sweep(str(tmp_path), (6.0,), (32, 33), (("swap", 100, None),))
    assert flown == [(32, cell_duration("swap", 100, 32)), (33, cell_duration("swap", 100, 33))]
    assert flown[0][1] != flown[1][1]
    assert doc["scenarios"][0]["duration_s"] == "per seed, as bench policy flies it"
