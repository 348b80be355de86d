"""Benchmarks that write JSON (and a PNG beside it). Timings are of this machine at the
time of the run; compare ratios within one run, not across machines."""

from __future__ import annotations

import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

from agents.features import EXPERIENCE, POS_WEIGHT

from ..decisions import SUBMIT_COPIES, submit
from ..launcher import Launcher, RunOptions
from ..proc import child_env


def _run(tmp: Path, scenario: str, n: int, duration: float, clock: str, seed: int = 1, stack: str = "hfgat") -> dict:
    out = tmp / f"{scenario}-{n}-{clock}-{stack}"
    res = Launcher(RunOptions(scenario, n, duration, seed, clock, True, str(out), quiet=True, figures=False,
                              stack=stack)).run()
    return {
        "uavs": n,
        "clock": clock,
        "stack": stack,
        "federated_learning": res.get("federated") is not None,
        "sim_s": res["sim_time_s"],
        "wall_s": res["wall_s"],
        "wall_s_per_sim_s": res["wall_s_per_sim_s"],
        "agent_compute_ms": res["decision_latency_ms"]["agent_compute"],
        "end_to_end_ms": res["decision_latency_ms"]["end_to_end"],
        "messages_per_uav_per_s": res["messages_per_uav_per_s"],
        "bytes_per_uav_per_s": res["bytes_per_uav_per_s"],
        "uav_pss_mb": res["memory"]["uav_pss_mb"],
        "uav_pss_total_mb": res["memory"]["uav_pss_total_mb"],
        "total_pss_mb": res["memory"]["total_pss_mb"],
        "distinct_uav_pids": res["distinct_uav_pids"],
        "cpu_seconds": {k: v for k, v in res.get("cpu_seconds", {}).items() if k != "basis"},
        "uav_cpu_ms_per_decision": res.get("uav_cpu_ms_per_decision"),
        "observations_published": res.get("observations_published"),
        "observations_answered": res.get("observations_answered"),
        "late_actions": res.get("late_actions"),
        "process_deaths": len(res["process_deaths"]),
        "missed_deadlines": res["missed_deadlines"],
        "collision_rate": res["collision_rate"],
        "end_reason": res["end_reason"],
        "results": str(out / "results.json"),
    }


def scale(sizes: list[int], duration: float, scenario: str, out_dir: str, stack: str = "hfgat") -> dict:
    """Lockstep runs of ``sizes`` UAV processes (realtime latency: :func:`realtime`)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs_dir = out / "scale-runs"
    rows = []
    for n in sizes:
        t0 = time.monotonic()
        print(f"bench scale: {n} UAV processes, lockstep, {duration:.0f} s simulated ...", file=sys.stderr, flush=True)
        rows.append(_run(runs_dir, scenario, n, duration, "lockstep", stack=stack))
        r = rows[-1]
        print(f"  {time.monotonic() - t0:.0f} s: {r['wall_s_per_sim_s']} wall s/sim s, PSS/UAV {r['uav_pss_mb']['mean']} MB, "
              f"{r['messages_per_uav_per_s']} msg/UAV/s", file=sys.stderr, flush=True)
    msg = {r["uavs"]: r["messages_per_uav_per_s"] for r in rows}
    mid = [v for n, v in msg.items() if n >= 50]
    spread = (max(mid) - min(mid)) / min(mid) if len(mid) > 1 else 0.0
    largest = max(rows, key=lambda r: r["uavs"])
    doc = {
        "benchmark": "scale",
        "scenario": scenario,
        "stack": stack,
        "duration_s": duration,
        "machine": {"python": platform.python_version(), "cpus": __import__("os").cpu_count(), "platform": platform.platform()},
        "lockstep": rows,
        "realtime": "see realtime.json (hfgat bench realtime)",
        "targets": {
            "largest_run_uavs": largest["uavs"],
            "largest_run_distinct_pids": largest["distinct_uav_pids"],
            "largest_run_max_uav_pss_mb": largest["uav_pss_mb"]["max"],
            "largest_run_uav_pss_at_most_25_mb": largest["uav_pss_mb"]["max"] <= 25.0,
            "max_uav_pss_mb_any_run": max(r["uav_pss_mb"]["max"] for r in rows),
            "messages_per_uav_spread_50_to_max": round(spread, 4),
            "messages_within_20_percent": spread <= 0.2,
        },
    }
    return _write_results(doc, out, "scale" if stack == "hfgat" else f"scale-{stack}", _figure)


def _figure(doc: dict, path: Path) -> None:
    from ..figures import pyplot

    plt = pyplot()
    rows = doc["lockstep"]
    n = [r["uavs"] for r in rows]
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.8))
    ax[0].plot(n, [r["wall_s_per_sim_s"] for r in rows], "o-")
    ax[0].set(xlabel="UAV processes", ylabel="wall s per simulated s", title="lockstep speed")
    ax[1].plot(n, [r["uav_pss_mb"]["mean"] for r in rows], "o-", label="mean")
    ax[1].plot(n, [r["uav_pss_mb"]["max"] for r in rows], "s--", label="max")
    ax[1].axhline(25, color="r", lw=0.8, label="target 25 MB")
    ax[1].set(xlabel="UAV processes", ylabel="PSS per UAV process (MB)", title="memory")
    ax[1].legend(fontsize=8)
    ax[2].plot(n, [r["messages_per_uav_per_s"] for r in rows], "o-")
    ax[2].set(xlabel="UAV processes", ylabel="messages per UAV per s", title="traffic per UAV", ylim=(0, None))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


_ECHO = r"""
import os, queue, sys, time, zenoh
from hfgat.zconf import client_config
from hfgat.proc import cpu_s
ep, n = sys.argv[1], int(sys.argv[2])
with zenoh.open(client_config([ep])) as s:
    q = queue.SimpleQueue()
    sub = s.declare_subscriber("probe/obs", lambda x: q.put(x.payload.to_bytes()))
    pub = s.declare_publisher("probe/act", congestion_control=zenoh.CongestionControl.BLOCK)
    tok = s.liveliness().declare_token("probe/alive")
    got, c0 = 0, None
    while got < n:
        try:
            d = q.get(timeout=5.0)
        except queue.Empty:
            break
        if c0 is None:
            c0 = cpu_s(os.getpid())
        pub.put(d[:120])
        got += 1
    print((cpu_s(os.getpid()) - c0) / max(got - 1, 1) * 1000.0, got, flush=True)
    time.sleep(0.3)
"""


def messaging_floor(n: int = 600, rate_hz: float = 50.0, payload: int = 1500) -> dict:
    """CPU of one Zenoh client process per observation -> action round with no decision
    work at all (a real router, two real processes): the floor under a UAV's cost."""
    import os
    import socket
    import subprocess

    import zenoh

    from ..zconf import client_config

    with socket.socket() as so:
        so.bind(("127.0.0.1", 0))
        port = so.getsockname()[1]
    ep = f"tcp/127.0.0.1:{port}"
    router = subprocess.Popen([sys.executable, "-m", "hfgat.router", "--listen", ep, "--run", "probe"],
                              env=child_env())
    echo = None
    try:
        time.sleep(1.0)
        echo = subprocess.Popen([sys.executable, "-c", _ECHO, ep, str(n)], stdout=subprocess.PIPE, text=True)
        with zenoh.open(client_config([ep])) as s:
            acks = [0]
            sub = s.declare_subscriber("probe/act", lambda x: acks.__setitem__(0, acks[0] + 1))
            pub = s.declare_publisher("probe/obs", congestion_control=zenoh.CongestionControl.BLOCK)
            end = time.monotonic() + 15.0
            while not list(s.liveliness().get("probe/alive")) and time.monotonic() < end:
                time.sleep(0.1)
            data = os.urandom(payload)
            for _ in range(n):
                pub.put(data)
                time.sleep(1.0 / rate_hz)
            out, _ = echo.communicate(timeout=30)
            sub.undeclare()
        ms, got = out.split()
        return {"cpu_ms_per_round": round(float(ms), 3), "rounds": int(got), "rate_hz": rate_hz,
                "observation_bytes": payload, "acks_seen": acks[0]}
    finally:
        for p in (echo, router):
            if p is not None and p.poll() is None:
                p.terminate()
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()


def realtime(sizes: list[int], duration: float, scenario: str, stacks: list[str], out_dir: str) -> dict:
    """Realtime runs of ``sizes`` UAV processes per stack: end-to-end latency against n
    (every observation counts: an answer that comes after the next observation is late,
    and is in the latency; one never given is counted as unanswered), and the CPU each
    role spent, to show where the machine's capacity goes."""
    import os

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs_dir = out / "realtime-runs"
    print("bench realtime: messaging floor (one Zenoh client, no decision work) ...", file=sys.stderr, flush=True)
    floor = messaging_floor()
    rows = []
    for stack in stacks:
        for n in sizes:
            print(f"bench realtime: {n} UAV processes, {stack}, {duration:.0f} s ...", file=sys.stderr, flush=True)
            r = _run(runs_dir, scenario, n, duration, "realtime", stack=stack)
            rows.append(r)
            ans = (r["observations_answered"] or 0) / max(r["observations_published"] or 1, 1)
            print(f"  e2e p95 {r['end_to_end_ms']['p95']} ms, answered {ans:.1%}, UAV CPU "
                  f"{r['uav_cpu_ms_per_decision']} ms/decision, cpu s {r['cpu_seconds']}", file=sys.stderr, flush=True)
    def capacity(stack):
        ok = [r["uavs"] for r in rows if r["stack"] == stack and r["end_to_end_ms"]["p95"] is not None
              and r["end_to_end_ms"]["p95"] <= 20.0
              and (r["observations_answered"] or 0) >= 0.99 * (r["observations_published"] or 1)]
        return max(ok) if ok else 0
    at100 = {r["stack"]: r for r in rows if r["uavs"] == 100}
    doc = {
        "benchmark": "realtime",
        "scenario": scenario,
        "duration_s": duration,
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform()},
        "messaging_floor": floor,
        "runs": rows,
        "targets": {
            "realtime_100_end_to_end_p95_ms": {k: v["end_to_end_ms"]["p95"] for k, v in at100.items()},
            "realtime_100_p95_at_most_20_ms": {k: (v["end_to_end_ms"]["p95"] or 1e9) <= 20.0 for k, v in at100.items()},
            "capacity_uavs_p95_at_most_20_ms_99pct_answered": {s: capacity(s) for s in stacks},
        },
    }
    return _write_results(doc, out, "realtime", _realtime_figure)


def _provenance(root: Path | None = None) -> dict:
    """When and from what code a result was written: the UTC time, the git commit of this
    checkout (and whether its code had uncommitted changes, result files aside; None
    outside a git checkout), the
    Python version and the host's CPU count."""
    import datetime
    import os
    import platform
    import subprocess

    root = root or Path(__file__).resolve().parents[2]
    commit = dirty = None
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                                timeout=10).stdout.strip() or None
        if commit:
            # the code's changes: result files written by an earlier benchmark do not count
            dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".",
                                         ":(exclude)bench/results"], cwd=root,
                                        capture_output=True, text=True, timeout=10).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        pass
    return {"written_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "git_commit": commit, "uncommitted_changes": dirty, "python": platform.python_version(),
            "cpus": os.cpu_count()}


def _write_results(doc: dict, out: Path, name: str, figure) -> dict:
    """NAME.json and NAME.png under ``out`` (with ``provenance``); the targets on the terminal."""
    doc = {**doc, "provenance": _provenance()}
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.json").write_text(json.dumps(doc, indent=1))
    figure(doc, out / f"{name}.png")
    print(json.dumps(doc["targets"], indent=1))
    print(f"wrote {out / (name + '.json')} and {out / (name + '.png')}")
    return doc


def _realtime_figure(doc: dict, path: Path) -> None:
    from ..figures import pyplot

    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    for stack in sorted({r["stack"] for r in doc["runs"]}):
        rows = [r for r in doc["runs"] if r["stack"] == stack]
        n = [r["uavs"] for r in rows]
        ax[0].plot(n, [r["end_to_end_ms"]["p95"] for r in rows], "o-", label=f"{stack} p95")
        ax[1].plot(n, [sum(r["cpu_seconds"].values()) / r["sim_s"] for r in rows], "o-", label=stack)
    ax[0].axhline(20, color="r", lw=0.8, label="target 20 ms")
    ax[0].set(xlabel="UAV processes (realtime)", ylabel="end-to-end latency (ms)", yscale="log",
              title="observation -> action at the world")
    ax[0].legend(fontsize=8)
    cpus = doc["machine"]["cpus"] or 1
    ax[1].axhline(cpus, color="r", lw=0.8, label=f"{cpus} CPUs")
    ax[1].set(xlabel="UAV processes (realtime)", ylabel="cores busy (all processes)", title="CPU used (at the line: saturated)")
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def layers(out_dir: str, n_uavs: int = 100, ticks: int = 200, checkpoint: str = "") -> dict:
    """Agent compute per decision in one process (torch one thread): layer 1 alone and
    layers 1+2, on observations of an urban mission of ``n_uavs`` flown in-process."""
    import torch

    from agents.agent import Agent, AgentConfig
    from agents.controller import ControllerParams
    from sim_world import spec as world_spec
    from sim_world.world import World

    from ..stats import percentiles

    torch.set_num_threads(1)
    spec = world_spec.load("urban", {"uavs": n_uavs, "seed": 4})
    w = World(spec)
    cp = ControllerParams(cruise_speed=w.sc.cruise_speed, v_max=spec.dynamics.v_max, planar=w.sc.planar)
    boxes = tuple(map(tuple, w.sc.boxes))
    agents = [Agent(AgentConfig("bench", i, (), 4, boxes, cp, True, "hfgat", n_uavs, checkpoint=checkpoint))
              for i in range(n_uavs)]
    l1, l12, total, nbrs = [], [], [], []
    print(f"bench layers: {n_uavs} agents in one process, {ticks} ticks ...", file=sys.stderr, flush=True)
    for tick in range(ticks):
        for o in w.observations():
            a = agents[o.uav].decide(o)
            w.apply_action(a)
            if tick >= 10:
                l1.append(a.l1_ms)
                total.append(a.compute_ms)
                nbrs.append(len(a.risks) // 2)
                if a.l2_ms >= 0:
                    l12.append(a.l1_ms + a.l2_ms)
        w.advance_tick()
    doc = {"benchmark": "layers", "n_uavs": n_uavs, "ticks": ticks, "clock": "thread CPU time per decision",
           "layer1_ms": percentiles(l1), "layers_1_and_2_ms": percentiles(l12), "decision_total_ms": percentiles(total),
           "local_neighbours": percentiles(nbrs),
           "targets": {"layer1_p95_at_most_2_ms": percentiles(l1)["p95"] <= 2.0,
                       "layers_1_and_2_p95_at_most_5_ms": percentiles(l12)["p95"] <= 5.0}}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    doc["provenance"] = _provenance()
    (out / "layers.json").write_text(json.dumps(doc, indent=1))
    print(json.dumps(doc, indent=1))
    return doc


AVOIDANCE_FAULTS = {"radio": {"base_loss": 0.10, "latency_ms": 50.0, "jitter_ms": 0.0}}


def avoidance(out_dir: str, n_urban: int = 100, seeds: tuple[int, ...] = (1, 2), planar_n: int = 30,
              urban_duration: float = 120.0) -> dict:
    """Collision and success rates: urban with HF-GAT (clean, and with 10 % loss, 50 ms
    latency and the position noise), and planar scenarios with HF-GAT, ORCA and the
    geometric controller side by side on the same seeds. Real multi-process runs."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs_dir = out / "avoidance-runs"

    def one(scenario, n, stack, seed, duration=None, overrides=None, tag=""):
        name = f"{scenario}-{n}-{stack}-s{seed}{tag}"
        print(f"bench avoidance: {name} ...", file=sys.stderr, flush=True)
        res = Launcher(RunOptions(scenario, n, duration, seed, "lockstep", True, str(runs_dir / name), quiet=True,
                                  figures=False, stack=stack, overrides=overrides, fl=False)).run()
        ra = res.get("risk_accuracy") or {}
        return {"scenario": scenario, "uavs": n, "stack": stack, "seed": seed, "faults": bool(overrides),
                "collision_rate": res["collision_rate"], "success_rate": res["success_rate"],
                "reflexive_share": res.get("reflexive_share"), "risk_auc": ra.get("auc"),
                "max_overlap_m": res["collision"]["max_overlap_depth_m"],
                "layer1_p95_ms": res["decision_latency_ms"]["layer1"]["p95"],
                "layers_1_and_2_p95_ms": res["decision_latency_ms"]["layers_1_and_2"]["p95"],
                "sim_s": res["sim_time_s"], "wall_s": res["wall_s"]}

    urban = [one("urban", n_urban, "hfgat", seeds[0], urban_duration),
             one("urban", n_urban, "hfgat", seeds[0], urban_duration, AVOIDANCE_FAULTS, "-faults")]
    planar = []
    for scenario in ("swap", "random"):
        for seed in seeds:
            for stack in ("hfgat", "orca", "geometric"):
                planar.append(one(scenario, planar_n, stack, seed))

    def mean(rows, key):
        v = [r[key] for r in rows if r[key] is not None]
        return round(sum(v) / len(v), 4) if v else None

    side = {}
    for scenario in ("swap", "random"):
        side[scenario] = {stack: {"collision_rate": mean([r for r in planar if r["scenario"] == scenario and r["stack"] == stack], "collision_rate"),
                                  "success_rate": mean([r for r in planar if r["scenario"] == scenario and r["stack"] == stack], "success_rate")}
                          for stack in ("hfgat", "orca", "geometric")}
    doc = {"benchmark": "avoidance", "clock": "lockstep", "seeds": list(seeds), "federated_learning": False,
           "urban": urban, "planar": planar,
           "planar_side_by_side": side,
           "faults": AVOIDANCE_FAULTS | {"position_noise": "Laplace, epsilon 0.5 per m (on in every run)"},
           "targets": {
               "urban_collision_rate_at_most_0.005": urban[0]["collision_rate"] <= 0.005,
               "urban_success_rate_at_least_0.97": urban[0]["success_rate"] >= 0.97,
               "urban_faults_collision_rate_at_most_0.02": urban[1]["collision_rate"] <= 0.02,
               "planar_at_least_as_good_as_orca": all(
                   side[s]["hfgat"]["collision_rate"] <= side[s]["orca"]["collision_rate"]
                   and side[s]["hfgat"]["success_rate"] >= side[s]["orca"]["success_rate"] for s in side),
           }}
    doc["provenance"] = _provenance()
    (out / "avoidance.json").write_text(json.dumps(doc, indent=1))
    _avoid_figure(doc, out / "avoidance.png")
    print(json.dumps({"planar_side_by_side": side, "urban": urban, "targets": doc["targets"]}, indent=1))
    return doc


def _avoid_figure(doc: dict, path: Path) -> None:
    from ..figures import pyplot

    plt = pyplot()
    side = doc["planar_side_by_side"]
    stacks = ("hfgat", "orca", "geometric")
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    for k, metric in enumerate(("collision_rate", "success_rate")):
        for s_i, scen in enumerate(side):
            vals = [side[scen][st][metric] or 0.0 for st in stacks]
            ax[k].bar([s_i * 4 + j for j in range(3)], vals, color=["tab:blue", "tab:orange", "tab:gray"])
        ax[k].set_xticks([s_i * 4 + 1 for s_i in range(len(side))], list(side))
        ax[k].set_title(metric.replace("_", " ") + " (blue HF-GAT, orange ORCA, grey geometric)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def federated(out_dir: str, n: int = 50, f: int = 15, duration: float = 40.0, seed: int = 1,
              attacks_: tuple[str, ...] = ("signflip", "scale", "gaussian", "labelflip", "alie", "ipm"),
              scenario: str = "crossing", name: str = "federated-crossing", server_lr: float = 0.2, extras: bool = True,
              summarize_only: bool = False, privacy_seeds: tuple[int, ...] = (1, 2, 3),
              attack_seeds: tuple[int, ...] = (1,), resume: bool = False, fl_pos_weight: float = POS_WEIGHT,
              fl_experience: int = EXPERIENCE) -> dict:
    """Layer-2 learning under attack: for each gradient attack with f of n UAVs Byzantine,
    trimmed mean (the paper) and FedAvg side by side; the clean run; the false-position
    attack; static epsilon 0.1 and 1.0 beside adaptive over ``privacy_seeds`` missions;
    and the trimmed mean's speed on 50 updates of 100 000 parameters. Real multi-process
    runs (lockstep), kept under NAME-runs/; ``summarize_only`` rebuilds NAME.json from
    them (after a change of the metrics) without running anything, ``resume`` runs only
    the missions that have no results there yet. With several ``attack_seeds`` the
    trimmed-mean run of each attack is repeated (FedAvg stays at the first seed) and the
    attack targets compare its mean with the mean of the clean runs of those seeds.

    Model accuracy is measured twice. Held out (the targets): each region's final model
    scored on the windows of another mission (seed 90001, flown by the geometric
    controller, labelled by the world's ground truth), as federated learning is judged on
    a test set. In run: the risk the UAVs predicted during the run against what then
    happened; that one is entangled with the closed loop (a model that makes UAVs avoid
    erases its own positives: a run can end without a near miss and score its negatives
    only), and is reported beside it."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs_dir = out / f"{name}-runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    held = _held_out_set(runs_dir / "held-out.npz", scenario, n, duration)

    def one(tag, run_seed=seed, **kw):
        path = runs_dir / tag / "results.json"
        if resume and path.exists():
            return _federated_row(tag, json.loads(path.read_text()), held)
        if summarize_only:
            if not path.exists():
                from ..errors import ConfigError

                raise ConfigError(f"bench federated --summarize-only: no {path} (run the benchmark first)")
            return _federated_row(tag, json.loads(path.read_text()), held)
        print(f"bench federated: {tag} ...", file=sys.stderr, flush=True)
        res = Launcher(RunOptions(scenario, n, duration, run_seed, "lockstep", True, str(runs_dir / tag), quiet=True,
                                  figures=False, server_lr=server_lr, fl_pos_weight=fl_pos_weight,
                                  fl_experience=fl_experience, **kw)).run()
        return _federated_row(tag, res, held)

    def tagged(base, s):
        return base if s == seed else f"{base}-s{s}"

    clean = one("clean")
    cleans = {s: clean if s == seed else one(tagged("clean", s), run_seed=s) for s in attack_seeds}
    rows = []
    for a in attacks_:
        for agg in ("trimmed-mean", "fedavg"):
            base = one(f"{a}-{agg}", byzantine=f, attack=a, aggregation=agg)
            row = {"attack": a, "aggregation": agg, **base}
            if agg == "trimmed-mean" and len(attack_seeds) > 1:
                runs = [base if s == seed else one(tagged(f"{a}-{agg}", s), run_seed=s, byzantine=f, attack=a,
                                                    aggregation=agg) for s in attack_seeds]
                row["seeds"] = {"seeds": list(attack_seeds), "runs": runs, "means": _means(runs),
                                "clean_means": _means([cleans[s] for s in attack_seeds]),
                                "collision_rate_max": max(r["collision_rate"] for r in runs)}
            rows.append(row)
    fp = one("false-position", byzantine=f, attack="false-position") if extras else None
    privacy = None
    if extras:
        def level(label, dp):
            runs = []
            for s in privacy_seeds:
                if dp is None:
                    runs.append(cleans[s] if s in cleans else one(tagged("clean", s), run_seed=s))
                else:
                    runs.append(one(f"static-{dp}" + ("" if s == seed else f"-s{s}"), run_seed=s, dp=f"static:{dp}"))
            return {"dp": label, "runs": runs, "means": _means(runs)}

        privacy = {"seeds": list(privacy_seeds), "adaptive": level("adaptive", None),
                   "static 0.1": level("static 0.1", "0.1"), "static 1.0": level("static 1.0", "1.0")}
    previous = out / f"{name}.json"
    if summarize_only and previous.exists() and "trimmed_mean_speed" in (old := json.loads(previous.read_text())):
        speed = old["trimmed_mean_speed"]      # as measured when the runs were made
    else:
        speed = aggregation_speed()
    doc = {"benchmark": "federated",
           "accuracy_basis": {
               "held_out_balanced_accuracy": "each region's final model on a held-out mission (another seed, geometric "
                                             "controller, the world's ground truth), risk at 0.8, mean over regions; "
                                             "the targets",
               "balanced_accuracy": "in run: the layer-1 risk the UAVs predicted against what then happened, at 0.8 "
                                    "(a run without a near miss: the negatives' recall); closed-loop, beside it"},
           "held_out_windows": int(len(held["y"])), "held_out_positives": int(held["y"].sum()),
           "uavs": n, "byzantine": f, "duration_s": duration, "seed": seed, "attack_seeds": list(attack_seeds),
           "server_lr": server_lr, "fl_pos_weight": fl_pos_weight, "fl_experience": fl_experience,
           "scenario": scenario, "clean_adaptive": clean, "attacks": rows, "false_position": fp,
           "privacy": privacy,
           "static_dp": {k: privacy[f"static {k}"]["runs"][privacy_seeds.index(seed)] for k in ("0.1", "1.0")}
           if privacy and seed in privacy_seeds else None,
           "trimmed_mean_50x100k_ms": speed["trimmed_mean_ms"]["compiled"], "trimmed_mean_speed": speed}
    doc["targets"] = _federated_targets(doc, "held_out_balanced_accuracy")
    doc["targets_in_run"] = _federated_targets(doc, "balanced_accuracy")
    doc["provenance"] = _provenance()
    (out / f"{name}.json").write_text(json.dumps(doc, indent=1))
    _federated_figure(doc, out / f"{name}.png")
    print(json.dumps({k: v for k, v in doc.items() if k not in ("attacks", "privacy")}, indent=1))
    for r in rows:
        print(r["attack"], r["aggregation"], "held-out BA", r["held_out_balanced_accuracy"], "in-run BA",
              r["balanced_accuracy"], "collisions", r["collision_rate"], "rejected byz/honest",
              r["byzantine_rejection_rate"], r["honest_rejection_rate"])
    if privacy:
        for k in ("adaptive", "static 1.0", "static 0.1"):
            p = privacy[k]
            print(k, "held-out BA", p["means"]["held_out_balanced_accuracy"], "in-run BA",
                  p["means"]["balanced_accuracy"], "epsilon spent", p["means"]["epsilon_spent_mean"])
    return doc


def _means(rows: list[dict]) -> dict:
    """Means over runs (of several seeds) of the accuracy and privacy figures."""
    return {k: _mean_of([r[k] for r in rows]) for k in
            ("held_out_balanced_accuracy", "balanced_accuracy", "held_out_auc", "epsilon_spent_mean")}


def _mean_of(values) -> float | None:
    v = [x for x in values if x is not None]
    return round(float(np.mean(v)), 4) if v else None


def _held_out_set(path: Path, scenario: str, n: int, duration: float, seed: int = 90_001) -> dict:
    """The held-out windows of bench federated: the shipped model's penultimate features
    of every layer-1 window of one mission and the world's labels (cached in ``path``,
    keyed by the checkpoint's hash)."""
    import hashlib

    from agents.agent import DEFAULT_CHECKPOINT
    from agents.tgat import HFGATModel

    from ..bench_privacy import _features

    digest = hashlib.sha256(Path(DEFAULT_CHECKPOINT).read_bytes()).hexdigest()
    key = f"{digest}|{scenario}|{n}|{duration}|{seed}"
    if path.exists():
        d = np.load(path)
        if str(d["key"]) == key:
            return {"z": d["z"].astype(np.float64), "y": d["y"].astype(np.float64), "uav": d["uav"]}
    print(f"bench federated: held-out set ({scenario}, {n} UAVs, {duration:.0f} s, seed {seed}) ...", file=sys.stderr,
          flush=True)
    model, _ = HFGATModel.load(DEFAULT_CHECKPOINT)
    d = _features(scenario, n, duration, seed, model)
    np.savez_compressed(path, z=d["z"].astype(np.float32), y=d["y"].astype(np.uint8), uav=d["uav"].astype(np.int32),
                        key=np.array(key))
    return d


def _federated_targets(doc: dict, basis: str) -> dict:
    """The issue's targets on one accuracy basis, each True/False (None where a run is
    missing). "Within k points" is read as "at most k points worse": an attacked run
    that scores better than the clean one has not been harmed. The privacy targets
    compare the means over the privacy seeds."""
    def close(row, points):
        if "seeds" in row:     # the means over the attack seeds, against the clean runs' mean
            b, clean = row["seeds"]["means"][basis], row["seeds"]["clean_means"][basis]
            coll = row["seeds"]["collision_rate_max"]
        else:
            b, clean, coll = row[basis], doc["clean_adaptive"][basis], row["collision_rate"]
        return None if b is None or clean is None else bool(b >= clean - points / 100.0 and coll <= 0.02)

    out = {f"{r['attack']}_trimmed_mean_at_most_5_points_below_clean_and_collisions_at_most_2_percent":
           close(r, 5) for r in doc["attacks"] if r["aggregation"] == "trimmed-mean"}
    fp, pv = doc.get("false_position"), doc.get("privacy")
    out["false_position_honest_collisions_at_most_2_percent"] = None if fp is None else fp["honest_collision_rate"] <= 0.02
    if pv:
        ad, s10, s01 = (pv[k]["means"][basis] for k in ("adaptive", "static 1.0", "static 0.1"))
        ok = None not in (ad, s10, s01)
        out["adaptive_at_most_2_points_below_static_1.0"] = bool(ad >= s10 - 0.02) if ok else None
        out["adaptive_at_least_12_points_above_static_0.1"] = bool(ad - s01 >= 0.12) if ok else None
    out["trimmed_mean_50x100k_at_most_5_ms"] = doc["trimmed_mean_50x100k_ms"]["median"] <= 5.0
    return out


def _federated_row(tag: str, res: dict, held: dict | None = None) -> dict:
    """One run of bench federated: safety, accuracy of the layer-1 risk (held out: the
    regions' final models on ``held``; in run: recomputed from the run's confusion
    counts, so a summary follows the current metric), detection, privacy."""
    from ..bench_privacy import score
    from ..metrics import balanced_accuracy

    ra = res.get("risk_accuracy") or {}
    fl = res.get("federated") or {}
    det = fl.get("detection", {})
    honest = [u for u in res["uavs"] if u["id"] not in set(fl.get("byzantine_uavs", []))]
    counts = [ra.get(k, 0) for k in ("tp", "fp", "fn", "tn")]
    tp, fp, fn, tn = counts
    thetas = [np.asarray(r["theta"], dtype=np.float64) for r in fl.get("regions", []) if r.get("theta")]
    scores = [score(t, held) for t in thetas] if held is not None and thetas else []
    return {"run": tag, "seed": res.get("seed"), "collision_rate": res["collision_rate"],
            "success_rate": res["success_rate"],
            "honest_collision_rate": round(sum(u["collided"] for u in honest) / max(len(honest), 1), 4),
            "held_out_balanced_accuracy": _mean_of([x["balanced_accuracy"] for x in scores]),
            "held_out_auc": _mean_of([x["auc"] for x in scores]),
            "balanced_accuracy": balanced_accuracy(*counts), "auc": ra.get("auc"),
            "near_misses": tp + fn, "false_positive_rate": round(fp / (fp + tn), 4) if fp + tn else None,
            "reflexive_share": res.get("reflexive_share"),
            "byzantine_rejection_rate": det.get("byzantine_rejection_rate"),
            "honest_rejection_rate": det.get("honest_rejection_rate"),
            "byzantine_rejected_persistent": det.get("byz_rej_persistent"),
            "byzantine_rejected_repeat": det.get("byz_rej_repeat"),
            "honest_rejected_repeat": det.get("hon_rej_repeat"),
            "epsilon_spent_mean": (fl.get("epsilon_spent") or {}).get("mean"),
            "epsilon_spent_max": (fl.get("epsilon_spent") or {}).get("max"),
            "model_versions": [r["model_version"] for r in fl.get("regions", [])],
            "threat_last": [r["threat"][-1]["theta"] if r["threat"] else None for r in fl.get("regions", [])]}


def _timed(fn, reps: int) -> dict:
    fn()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return {"median": round(float(np.median(times)), 3), "p95": round(float(np.percentile(times, 95)), 3),
            "max": round(float(np.max(times)), 3)}


def aggregation_speed(n: int = 50, d: int = 100_000, reps: int = 50, out_dir: str | None = None) -> dict:
    """Trimmed mean of n float32 updates of d parameters (f = (n - 1) // 3): the compiled
    kernel and the numpy sort side by side in one process (compare the ratio: this
    machine is shared), FedAvg's plain mean as the floor, the kernel's one-off compile."""
    import numba

    from fedmath import trim_kernel
    from fedmath.aggregate import byzantine_bound, trimmed_mean

    f = byzantine_bound(n)
    g = np.random.default_rng(0).normal(size=(n, d)).astype(np.float32)
    t0 = time.perf_counter()
    trim_kernel.trimmed_mean_compiled(g, f)
    compile_s = time.perf_counter() - t0
    err = float(np.abs(trimmed_mean(g, f, finite=True) - trimmed_mean(g.astype(np.float64), f)).max())
    doc = {"benchmark": "aggregate", "n": n, "d": d, "f": f, "dtype": "float32", "reps": reps,
           "threads": numba.get_num_threads(), "compile_s": round(compile_s, 2), "max_abs_error_vs_float64": err,
           "trimmed_mean_ms": {"compiled": _timed(lambda: trimmed_mean(g, f, finite=True), reps),
                               "numpy_sort": _timed(lambda: trimmed_mean(g, f), reps)},
           "fedavg_mean_ms": _timed(lambda: g.mean(axis=0), reps)}
    tm = doc["trimmed_mean_ms"]
    doc["speedup_median"] = round(tm["numpy_sort"]["median"] / tm["compiled"]["median"], 2)
    doc["targets"] = {"trimmed_mean_50x100k_ms_median": tm["compiled"]["median"], "target_ms": 5.0,
                      "met": tm["compiled"]["median"] <= 5.0}
    if out_dir:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        doc["provenance"] = _provenance()
        (out / "aggregate.json").write_text(json.dumps(doc, indent=1))
        print(json.dumps(doc, indent=1))
        print(f"wrote {out / 'aggregate.json'}")
    return doc


def _federated_figure(doc: dict, path: Path) -> None:
    """Held-out balanced accuracy and Byzantine / honest rejection per attack, trimmed
    mean beside FedAvg, with the clean run as a line; adaptive against static epsilon
    over the privacy seeds."""
    from ..figures import pyplot

    plt = pyplot()
    rows = doc["attacks"]
    attacks = sorted({r["attack"] for r in rows}, key=[r["attack"] for r in rows].index)
    fig, ax = plt.subplots(1, 3, figsize=(15, 3.8), gridspec_kw={"width_ratios": [3, 3, 1.6]})
    for k, agg in enumerate(("trimmed-mean", "fedavg")):
        xs = [i + 0.4 * k - 0.2 for i in range(len(attacks))]

        def col(key):
            # the mean over the seeds where the attack was repeated (what the targets judge)
            return [next(((r["seeds"]["means"][key] if key in r.get("seeds", {}).get("means", {}) else r[key]) or 0
                          for r in rows if r["attack"] == a and r["aggregation"] == agg), 0) for a in attacks]

        ax[0].bar(xs, col("held_out_balanced_accuracy"), 0.4, label=agg + (" (mean of seeds)" if k == 0 else ""))
        for x, a in zip(xs, attacks):
            r = next((r for r in rows if r["attack"] == a and r["aggregation"] == agg and r.get("seeds")), None)
            if r:
                vals = [v["held_out_balanced_accuracy"] for v in r["seeds"]["runs"]]
                ax[0].plot([x] * len(vals), vals, "o", color="0.3", ms=2.5)
        ax[0].plot(xs, col("balanced_accuracy"), "kx", ms=5, label="in run" if k == 0 else None)
        ax[1].bar(xs, col("byzantine_rejection_rate"), 0.4, label=f"{agg}: Byzantine rejected")
        ax[1].plot(xs, col("honest_rejection_rate"), "k_", ms=14, label="honest rejected" if k == 0 else None)
    pv = doc.get("privacy")
    clean = (pv["adaptive"]["means"]["held_out_balanced_accuracy"] if pv
             else doc["clean_adaptive"]["held_out_balanced_accuracy"])
    if clean is not None:
        ax[0].axhline(clean, color="k", lw=0.8, ls="--", label="clean runs" if pv else "clean run")
    for a in ax[:2]:
        a.set_xticks(range(len(attacks)), attacks, fontsize=8)
    ax[0].set(ylabel="held-out balanced accuracy at 0.8", ylim=(0, 1),
              title=f"{doc['uavs']} UAVs, {doc['byzantine']} Byzantine ({doc['scenario']}, eta {doc['server_lr']})")
    ax[1].set(ylabel="share of updates rejected", ylim=(0, 1.05), title="detection")
    if pv:
        levels = ("adaptive", "static 1.0", "static 0.1")
        for i, k in enumerate(levels):
            vals = [r["held_out_balanced_accuracy"] for r in pv[k]["runs"] if r["held_out_balanced_accuracy"] is not None]
            ax[2].bar(i, pv[k]["means"]["held_out_balanced_accuracy"] or 0, 0.6, color="tab:blue" if i == 0 else "tab:gray")
            ax[2].plot([i] * len(vals), vals, "ko", ms=3)
        ax[2].set_xticks(range(len(levels)), levels, fontsize=8)
        ax[2].set(ylim=(0, 1), title=f"no attack, seeds {_seed_list(pv['seeds'])}")
    for a in ax[:2]:
        if rows:
            a.legend(fontsize=7)
        else:                           # a privacy-only benchmark (--attacks "")
            a.clear()
            a.axis("off")
    if not rows:
        ax[0].text(0.5, 0.5, "no attack runs (--attacks \"\")", ha="center", va="center", transform=ax[0].transAxes)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


class _PeerNet:
    """A router and ledger peer processes on loopback for the ledger benchmarks."""

    def __init__(self, n: int, run: str, tmp: Path, udp: bool = False, extra: dict | None = None) -> None:
        import subprocess

        from ..zconf import free_port, tcp_endpoint, wait_port

        self.n, self.run, self.tmp = n, run, tmp
        self.port = free_port()
        tcp = tcp_endpoint("127.0.0.1", self.port)
        self.client_ep = tcp
        peer_ep = f"udp/127.0.0.1:{self.port}" if udp else tcp
        listen = ["--listen", tcp] + (["--listen", peer_ep] if udp else [])
        self.procs = [subprocess.Popen([sys.executable, "-m", "hfgat.router", *listen, "--run", run],
                                       start_new_session=True, env=child_env())]
        self.peer_procs = {}
        try:
            wait_port("127.0.0.1", self.port, 20)
            for i in range(n):
                cfg = tmp / f"{run}-peer{i}.json"
                cfg.write_text(json.dumps({"run": run, "connect": [peer_ep], "index": i, "peers": n, "seed": 1,
                                           "out": str(tmp / run), **((extra or {}).get(i, {}))}))
                p = subprocess.Popen([sys.executable, "-m", "ledger", "--config", str(cfg)], start_new_session=True,
                                     env=child_env(),
                                     stderr=open(tmp / f"{run}-peer{i}.log", "w"))
                self.procs.append(p)
                self.peer_procs[i] = p
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        from ..proc import stop_processes

        stop_processes(self.procs)

    def results(self) -> list[dict]:
        return [json.loads(f.read_text()) for f in sorted((self.tmp / self.run).glob("ledger-*.json"))]


def _wait_alive(session, keys, want: int, timeout: float = 60.0) -> None:
    import time as _time

    alive = set()
    ls = session.liveliness().declare_subscriber(keys.alive("ledger", "*"), lambda x: alive.add(str(x.key_expr)),
                                                 history=True)
    end = _time.monotonic() + timeout
    while len(alive) < want and _time.monotonic() < end:
        _time.sleep(0.05)
    ls.undeclare()
    if len(alive) < want:
        raise RuntimeError(f"only {len(alive)} of {want} ledger peers came up")


def _host_cpu() -> list[int] | None:
    """The machine's CPU time so far, per state (user nice system idle iowait irq softirq
    steal ...), from /proc/stat's first line; None where there is none (not Linux)."""
    try:
        with open("/proc/stat") as f:
            return [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None


def _host_shares(a: list[int] | None, b: list[int] | None) -> dict:
    """Shares of the machine's CPU time between two _host_cpu readings: idle, and stolen
    by the hypervisor (a virtual CPU that the host does not run: on this VM a few percent
    of steal came with the slowest consensus runs)."""
    if not a or not b or len(a) < 8 or len(b) < 8 or sum(b) <= sum(a):
        return {}
    total = sum(b) - sum(a)
    return {"idle_percent": round(100.0 * (b[3] - a[3]) / total, 2),
            "steal_percent": round(100.0 * (b[7] - a[7]) / total, 2)}


def _consensus(tmp: Path, peers: int, transactions: int, interval_ms: float, tag: str, crash: int | None = None,
               fork: int | None = None, loss_percent: float = 0.0, peer_cfg: dict | None = None,
               copies: int = SUBMIT_COPIES) -> dict:
    """Submission (through ``copies`` random honest live peers, as a regional server
    submits) to final order at every honest live peer, for one network condition."""
    import random
    import threading
    import time as _time
    from contextlib import nullcontext

    import msgpack
    import zenoh

    from .. import netfault
    from ..keys import Keys
    from ..stats import percentiles
    from ..zconf import client_config

    if loss_percent and netfault.available():
        return {"condition": tag, "skipped": netfault.available()}
    run = f"bl{tag.replace('_', '')[:10]}"
    extra = {i: dict(peer_cfg or {}) for i in range(peers)}
    if fork is not None:
        extra[fork]["behaviour"] = "fork"
    net = _PeerNet(peers, run, tmp, udp=bool(loss_percent), extra=extra)
    honest = [i for i in range(peers) if i not in (crash, fork)]
    lock = threading.Lock()
    seen: dict[bytes, dict[int, float]] = {}
    sent: dict[bytes, float] = {}
    try:
        keys = Keys(run)
        with zenoh.open(client_config([net.client_ep])) as s:
            def on_order(sample):
                m = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
                with lock:
                    seen.setdefault(m["tx"], {})[m["peer"]] = _time.monotonic()

            sub = s.declare_subscriber(keys.ledger_ordered("*"), on_order)
            _wait_alive(s, keys, peers)
            _time.sleep(1.0)
            if crash is not None:
                net.peer_procs[crash].kill()   # crashed: gone without a word
                _time.sleep(0.5)
            rng = random.Random(0)

            def through() -> list[int]:      # distinct honest live peers, at random
                return rng.sample(honest, min(copies, len(honest)))

            resent = 0
            lossy = netfault.ingress_loss(loss_percent, proto="udp", port=net.port) if loss_percent else nullcontext()
            print(f"bench ledger: consensus, {tag}: {peers} peers, {transactions} decisions ...", file=sys.stderr,
                  flush=True)
            host0 = _host_cpu()
            with lossy:
                for k in range(transactions):
                    tx = f"adopt model region=0 version={k} sha256={k:064x}".encode()
                    with lock:
                        sent[tx] = _time.monotonic()
                    submit(s, keys, tx, through())
                    _time.sleep(interval_ms / 1000.0)
                end = _time.monotonic() + 60
                retry_at = _time.monotonic() + 1.0
                while _time.monotonic() < end:
                    if _time.monotonic() > retry_at:
                        # a submission lost on the way is sent again (the ledger orders a
                        # decision once however often it comes); latency counts from the first
                        with lock:
                            lost = [tx for tx in sent if not seen.get(tx)]
                        for tx in lost:
                            submit(s, keys, tx, through())
                        resent += len(lost)
                        retry_at = _time.monotonic() + 1.0
                    with lock:
                        if all(all(p in seen.get(tx, {}) for p in honest) for tx in sent):
                            break
                        # over a lossy link some copies of the ordered stream are lost: once
                        # every decision was seen ordered somewhere, give the rest a moment
                        if loss_percent and all(seen.get(tx) for tx in sent):
                            _time.sleep(3.0)
                            break
                    _time.sleep(0.05)
            host1 = _host_cpu()
            sub.undeclare()
    finally:
        net.close()
    import hashlib

    res = {r["peer"]: r for r in net.results()}
    # when each honest peer ordered each decision, from the peers' own records (the ordered
    # stream itself crosses the lossy link in the loss condition); CLOCK_MONOTONIC is
    # shared by the processes of this host
    lat = []
    for tx, t0 in sent.items():
        d = hashlib.sha256(tx).hexdigest()[:24]
        at = [res.get(p, {}).get("ordered_at", {}).get(d) for p in honest]
        if all(a is not None for a in at):
            lat.append((max(at) - t0) * 1000.0)
    seqs = [res[p]["order"] for p in honest if p in res]
    k = min(len(x) for x in seqs)
    return {"condition": tag, "peers": peers, "honest_live": len(honest), "crashed": crash, "forking": fork,
            "loss_percent": loss_percent, "transport": "udp" if loss_percent else "tcp",
            "decisions": transactions, "submitted_through": copies, "resubmitted": resent, "ordered_at_every_honest_peer": len(lat),
            "orders_agree": len(seqs) == len(honest) and all(x[:k] == seqs[0][:k] for x in seqs),
            "common_prefix_events": k,
            "forker_detected_by": [p for p in honest if fork is not None and fork in res.get(p, {}).get("forkers", [])],
            "consensus_latency_ms": percentiles(lat),
            "gossip": sorted({r.get("gossip", "?") for r in res.values()}),
            "events_per_peer": max((r["events"] for r in res.values()), default=0),
            "host_cpu": _host_shares(host0, host1),
            "relay_counts": {k: sum(r.get("relay", {}).get(k, 0) for r in res.values())
                             for k in sorted({k for r in res.values() for k in r.get("relay", {})})}}


def _proc_cpu_s(pids: list[int]) -> float:
    """User + system CPU seconds of the processes so far (Linux /proc)."""
    import os

    tick = os.sysconf("SC_CLK_TCK")
    total = 0
    for pid in pids:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        total += int(fields[11]) + int(fields[12])      # utime, stime (fields 14, 15)
    return total / tick


def _tcp_bytes_at_port(port: int) -> tuple[int, int] | None:
    """Bytes received and sent, summed over the established TCP connections whose local
    port is ``port`` (a router's accepted connections), from the kernel's tcp_info
    (``ss -ti``); None where ``ss`` is missing or does not report them."""
    import re
    import shutil
    import subprocess

    if shutil.which("ss") is None:
        return None
    out = subprocess.run(["ss", "-tinHO", "state", "established", "sport", "=", f":{port}"],
                         capture_output=True, text=True).stdout
    lines = [ln for ln in out.splitlines() if ln.strip()]
    if not lines:
        return None

    def field(name: str, line: str) -> int:      # ss leaves a counter out while it is 0
        m = re.search(rf"\b{name}:(\d+)", line)
        return int(m.group(1)) if m else 0

    return sum(field("bytes_received", ln) for ln in lines), sum(field("bytes_sent", ln) for ln in lines)


def _audit_submissions(events: int) -> list[bytes]:
    """The critical-event submissions every audit run replays (signed, with their proofs)."""
    from compliance.entry import critical_event
    from hfgat.identity import uav_key

    return [critical_event(uav_key(1, u), u, 1.0 + u, "reflexive", 40.0 + u % 50, 7.5, 400.0, 15.0)
            for u in range(events)]


def _audit_mode(tmp: Path, peers: int, mode: str, subs: list[bytes], sth_interval_s: float | None = None) -> dict:
    """One fresh network of ``peers`` peers taking ``subs`` 50 ms apart (``mode`` hfgat:
    each to one peer's audit log; blockchain: each through consensus; idle, idle_push:
    nothing; a _push suffix: push gossip), and what it spent from the first submission
    on. ``sth_interval_s``: the peers' tree-head interval (None: their default)."""
    import random
    import time as _time

    import zenoh

    from ..keys import Keys
    from ..stats import percentiles
    from ..zconf import client_config

    run = f"ba{mode.replace('_', '')}" + ("" if sth_interval_s is None else f"s{round(sth_interval_s * 1000)}")
    extra = ({"gossip": "push"} if mode.endswith("_push") else {}) | (
        {} if sth_interval_s is None else {"sth_interval_s": sth_interval_s})
    net = _PeerNet(peers, run, tmp, extra={i: extra for i in range(peers)})
    t0 = None
    try:
        keys = Keys(run)
        with zenoh.open(client_config([net.client_ep])) as s:
            _wait_alive(s, keys, peers)
            _time.sleep(2.0)
            rng = random.Random(1)
            at = "" if sth_interval_s is None else f" (tree heads every {sth_interval_s:g} s)"
            print(f"bench ledger: audit overhead, {mode}{at}: {len(subs)} critical events ...", file=sys.stderr, flush=True)
            # CPU from here on, read from the kernel: the peers' start-up (imports,
            # bytecode compilation) varies by a second between runs, i.e. by more
            # than the difference being measured
            pids = [p.pid for p in net.peer_procs.values()]
            cpu0 = _proc_cpu_s(pids)
            router0 = _proc_cpu_s([net.procs[0].pid])
            # what the network carries, at the router that every message crosses: the
            # TCP bytes it receives (every message sent, once) and sends (every
            # delivery, once per receiver), with Zenoh's framing; the processes' own counts
            # above see a publication to six peers once and six queries six times
            wire0 = _tcp_bytes_at_port(net.port)
            t0 = _time.monotonic()
            client_bytes = 0
            if not mode.startswith("idle"):
                for raw in subs:
                    key = (keys.ledger_store(rng.randrange(peers)) if mode == "hfgat"
                           else keys.ledger_submit(rng.randrange(peers)))
                    payload = raw if mode == "hfgat" else b"chain " + raw
                    client_bytes += len(payload)
                    s.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
                    _time.sleep(0.05)
            # let it finish: what the pipeline needs to log everything (bounded)
            _time.sleep(12.0 + (sth_interval_s or 0.0))
            wall = _time.monotonic() - t0
            cpu = _proc_cpu_s(pids) - cpu0
            router_cpu = _proc_cpu_s([net.procs[0].pid]) - router0
            wire1 = _tcp_bytes_at_port(net.port)
    finally:
        net.close()
    res = net.results()
    sent = sum(sum(r["bytes_sent"].values()) + r["dht"]["bytes_out"] for r in res) + client_bytes
    return {"mode": mode, "wall_s": round(wall, 2), "bytes": sent, "cpu_s": round(cpu, 3),
            "router_cpu_s": round(router_cpu, 3),
            "wire_bytes": ({"into_router": wire1[0] - wire0[0], "out_of_router": wire1[1] - wire0[1]}
                           if wire0 and wire1 else None),
            "cpu_s_with_startup": round(sum(r["cpu_s"] for r in res), 3),
            "logged": [r["audit"]["logged"] for r in res], "audit_records_stored": sum(r["audit"]["audit_records_stored"] for r in res),
            "record_delay_ms": percentiles([d for r in res for d in r["audit"].get("record_delays_ms", [])]),
            "chain_blocks": [r["chain"]["blocks"] for r in res],
            "bytes_by_kind": {k: sum(r["bytes_sent"].get(k, 0) for r in res) for k in ("gossip", "ordered", "sth")}
            | {"dht": sum(r["dht"]["bytes_out"] for r in res), "client": client_bytes}}


def _audit_per_event(row: dict, base: dict, events: int) -> dict:
    """What ``row``'s network spent per event beyond the idle network ``base`` (scaled to
    the same wall time)."""
    scale = row["wall_s"] / base["wall_s"]

    def diff(f):
        return (f(row) - f(base) * scale) / events

    got = {"bytes_sent": round(diff(lambda r: r["bytes"]), 1),
           "cpu_ms_peers": round(diff(lambda r: r["cpu_s"]) * 1000.0, 3)}
    got["cpu_ms"] = round(got["cpu_ms_peers"] + diff(lambda r: r["router_cpu_s"]) * 1000.0, 3)
    if row["wire_bytes"] and base["wire_bytes"]:
        got["bytes"] = round(diff(lambda r: r["wire_bytes"]["into_router"] + r["wire_bytes"]["out_of_router"]), 1)
    return got


def _audit_reduction(a: dict, b: dict) -> dict:
    return {what: round(1 - a[k] / b[k], 4) if k in a and k in b and b[k] > 0 else None
            for what, k in (("bytes", "bytes"), ("cpu", "cpu_ms"), ("bytes_sent", "bytes_sent"),
                            ("cpu_peers", "cpu_ms_peers"))}


def _audit_bytes_floor(subs: list[bytes], peers: int) -> dict:
    """What an audit path that keeps whole records at every peer (as a DHT of k = 20 does
    with 4-10 peers) must put through the router per event, from the records this code
    makes of ``subs``. The floor: every peer must receive the UAV's proofs and signature
    (the submission) at least once, and they enter the router at least once: (peers + 1)
    x the submission, whatever the protocol. This design's own minimum: the submission in
    and out (to its peer), then the stored record (the submission, its inclusion path, the
    tree head co-signed by the fewest witnesses that make it valid, 2/3, as a signed DHT
    record) in once and out to every other peer: 2 x submission + peers x record. Neither
    counts framing, RPC envelopes, replies or tree-head traffic."""
    import math

    import msgpack

    from hfgat.identity import peer_key, uav_key
    from ledger import records
    from ledger.audit import audit_salt, build_log
    from ledger.dht import record_to_wire

    per_log = max(1, len(subs) // peers)
    entries = []
    for raw in subs:
        m = msgpack.unpackb(raw, raw=False)
        entries.append((m["uav"], uav_key(1, m["uav"]), m["event"], m["proof"]))
    signers = math.ceil(2 * peers / 3)
    keys = [peer_key(1, i) for i in range(peers)]
    stored = []
    for b0 in range(0, len(entries), per_log):
        for rec in build_log(entries[b0:b0 + per_log], keys, signers=signers):
            dht = records.sign(keys[0], rec.to_bytes(), rec.tree_size, audit_salt(rec.proof))
            stored.append(len(msgpack.packb(record_to_wire(dht))))
    sub_b = sum(len(x) for x in subs) / len(subs)
    rec_b = sum(stored) / len(stored)
    return {"submission_bytes": round(sub_b, 1), "stored_record_bytes": round(rec_b, 1),
            "cosigners": signers, "entries_per_log": per_log,
            "bytes_per_event": round((peers + 1) * sub_b, 1),
            "counted": "(peers + 1) x submission: every peer receives the proofs and signature once, and they "
                       "enter the router once; no framing, envelopes, replies or tree heads",
            "this_design_bytes_per_event": round(2 * sub_b + peers * rec_b, 1),
            "this_design_counted": "2 x submission (into and out of the router) + peers x stored record (in "
                                   "once, out to every other peer)"}


def _audit_overhead(tmp: Path, peers: int, subs: list[bytes], push: bool = True) -> dict:
    """Bytes sent and CPU per logged critical event: HF-GAT (the record to one peer, into
    that peer's log, tree heads co-signed by the other peers as witnesses, the audit
    record in the DHT; no consensus) and
    blockchain logging (the whole record through consensus, checked and chained by every
    peer), on fresh 7-peer networks, minus what an idle network of the same size spends
    in the same time. CPU is counted from the first submission on (start-up excluded).
    ``push``: also blockchain logging on push gossip (and its idle network)."""
    events = len(subs)
    idle, hf, bc = (_audit_mode(tmp, peers, m, subs) for m in ("idle", "hfgat", "blockchain"))
    idle_push, bc_push = ((_audit_mode(tmp, peers, "idle_push", subs), _audit_mode(tmp, peers, "blockchain_push", subs))
                          if push else (None, None))
    a, b = _audit_per_event(hf, idle, events), _audit_per_event(bc, idle, events)
    doc = {"peers": peers, "events": events, "idle": idle, "hfgat": hf, "blockchain": bc,
           "per_event": {"hfgat": a, "blockchain": b}, "reduction": _audit_reduction(a, b),
           "complete": {"hfgat": sum(hf["logged"]) == events and hf["audit_records_stored"] == events,
                        "blockchain": all(x == events for x in bc["chain_blocks"])}}
    if push:
        bp = _audit_per_event(bc_push, idle_push, events)
        doc.update({"idle_push": idle_push, "blockchain_push": bc_push,
                    "reduction_vs_push_gossip_blockchain": _audit_reduction(a, bp)})
        doc["per_event"]["blockchain_push"] = bp
        doc["complete"]["blockchain_push"] = all(x == events for x in bc_push["chain_blocks"])
    return doc


def _audit_repeated(tmp: Path, peers: int, events: int, repeats: int, push: bool = True) -> dict:
    """The audit-overhead comparison ``repeats`` times on fresh networks. Each per-event
    CPU figure is a difference against an idle network measured in its own run, which
    moves by a few tenths of a core between runs (1-2 ms per event): the targets are
    judged on the means over the runs, and every run is kept."""
    subs = _audit_submissions(events)
    runs = [_audit_overhead(tmp, peers, subs, push) for _ in range(repeats)]
    modes = ("hfgat", "blockchain", "blockchain_push") if push else ("hfgat", "blockchain")

    def mean(mode: str, what: str) -> float:
        return round(sum(r["per_event"][mode][what] for r in runs) / len(runs), 3)

    what = [k for k in ("bytes", "cpu_ms", "bytes_sent", "cpu_ms_peers") if all(k in r["per_event"]["hfgat"] for r in runs)]
    pe = {m: {k: mean(m, k) for k in what} for m in modes}

    floor = _audit_bytes_floor(subs, peers)
    if "bytes" in what and pe["blockchain"]["bytes"] > 0:
        floor["reduction_at_most"] = round(1 - floor["bytes_per_event"] / pe["blockchain"]["bytes"], 4)
        floor["this_design_reduction_at_most"] = round(1 - floor["this_design_bytes_per_event"]
                                                       / pe["blockchain"]["bytes"], 4)
    return {"peers": peers, "events": events, "repeats": repeats, "runs": runs, "per_event": pe,
            "bytes_floor_whole_records_at_every_peer": floor,
            "baseline": "blockchain logging over the ledger's default (relay) gossip: the targets are judged on it",
            "measures": {"bytes": "TCP bytes through the router (received plus sent, from the kernel's tcp_info): "
                                  "what the network carries, every delivery counted; the targets are judged on it",
                         "bytes_sent": "payload bytes the processes hand to Zenoh (one publication to six "
                                       "peers counts once)",
                         "cpu_ms": "CPU of the peers and of the router they all talk through (the targets)",
                         "cpu_ms_peers": "CPU of the peers alone"},
            "reduction": _audit_reduction(pe["hfgat"], pe["blockchain"]),
            **({"reduction_vs_push_gossip_blockchain": _audit_reduction(pe["hfgat"], pe["blockchain_push"])}
               if push else {}),
            "reduction_per_run": [r["reduction"] for r in runs],
            "complete": {m: all(r["complete"][m] for r in runs) for m in modes}}


def _dht(tmp: Path, nodes: int, gets: int, per_host: int = 16) -> dict:
    """Get latency and lookup rounds in a DHT of ``nodes`` nodes hosted by several
    processes (each node its own Zenoh session), read from a client node."""
    import math
    import subprocess
    import time as _time

    import zenoh
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    from ledger.dht import DHTNode
    from ledger.dht_host import node_ids
    from ledger.records import sign

    from ..proc import stop_processes
    from ..stats import percentiles
    from ..zconf import client_config, free_port, tcp_endpoint, wait_port

    port = free_port()
    ep = tcp_endpoint("127.0.0.1", port)
    base = "hfgat/benchdht"
    procs = [subprocess.Popen([sys.executable, "-m", "hfgat.router", "--listen", ep, "--run", "benchdht"],
                              start_new_session=True, env=child_env())]
    try:
        wait_port("127.0.0.1", port, 20)
        for first in range(0, nodes, per_host):
            procs.append(subprocess.Popen([sys.executable, "-m", "ledger.dht_host", "--connect", ep, "--base", base,
                                           "--first", str(first), "--count", str(min(per_host, nodes - first)),
                                           "--seed", "3"], start_new_session=True, env=child_env()))
        with zenoh.open(client_config([ep])) as s:
            up = set()
            ls = s.liveliness().declare_subscriber(f"{base}/alive/dht/*", lambda x: up.add(str(x.key_expr)), history=True)
            end = _time.monotonic() + 120
            while len(up) < nodes and _time.monotonic() < end:
                _time.sleep(0.1)
            ls.undeclare()
            print(f"bench ledger: DHT of {len(up)} nodes, {gets} gets ...", file=sys.stderr, flush=True)
            writer = DHTNode(s, base, Ed25519PrivateKey.generate())
            reader_s = zenoh.open(client_config([ep]))
            reader = DHTNode(reader_s, base, Ed25519PrivateKey.generate())
            ids = node_ids(3, nodes)
            writer.bootstrap([ids[0]], retry_s=5.0)
            reader.bootstrap([ids[1]], retry_s=5.0)
            owner = Ed25519PrivateKey.generate()
            recs = [sign(owner, f"audit record {k}".encode() * 20, 1, f"event-{k}".encode()) for k in range(gets)]
            replicas = [writer.put(r) for r in recs]
            times, rounds, found = [], [], 0
            for r in recs:
                reader.lookup_rounds.clear()
                t = time.perf_counter()
                got = reader.get(r.key)
                times.append((time.perf_counter() - t) * 1000.0)
                rounds.append(max(reader.lookup_rounds))
                found += got == r
            stats = dict(reader.stats)
            writer.close()
            reader.close()
            reader_s.close()
    finally:
        stop_processes(procs)
    bound = math.ceil(math.log2(nodes))
    return {"nodes": nodes, "hosts": math.ceil(nodes / per_host), "gets": gets, "found": found,
            "replicas_per_put": percentiles(replicas), "get_ms": percentiles(times), "lookup_rounds": percentiles(rounds),
            "max_rounds": max(rounds), "rounds_bound_ceil_log2_n": bound, "reader_stats": stats}


def _verify_us(reps: int = 2000) -> dict:
    """One Ed25519 verification, microseconds: libsodium (what the ledger uses) and OpenSSL
    through cryptography (what it used before), same key, message and signature."""
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    from hfgat.ed25519 import verify
    from ledger.records import public_bytes

    key = Ed25519PrivateKey.generate()
    pub, msg = public_bytes(key), bytes(200)
    sig, openssl = key.sign(msg), key.public_key()
    t = time.perf_counter()
    for _ in range(reps):
        verify(pub, sig, msg)
    sodium = (time.perf_counter() - t) / reps * 1e6
    t = time.perf_counter()
    for _ in range(reps):
        openssl.verify(sig, msg)
    return {"libsodium": round(sodium, 1), "openssl": round((time.perf_counter() - t) / reps * 1e6, 1)}


def consensus_model(n: int = 7, steps_per_peer: int = 120, seeds: int = 3) -> dict:
    """What the consensus latency target asks of a machine, measured without transport:
    n members build a graph in one process (the real Hashgraph, real Ed25519
    signatures), counting the events made network-wide from an event's creation to its
    final order at every member, and the CPU one insertion costs.

    push: push-sync with random peer choice, one sync = one new event (the receiver's,
    other-parent the sender's head), a sync carries all the sender holds. relay: each
    event is known to all at once and names one of the least recently named half of the
    others to make the next event on top of it. Latency on a real network is at least
    events / (events per second): push, n syncs in parallel; relay, one hop at a time."""
    import random

    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
    from cryptography.hazmat.primitives.serialization import Encoding, PublicFormat

    from ledger.hashgraph import Hashgraph, make_event

    from ..stats import percentiles

    lags = {"push": [], "relay": []}
    inserts, cpu = 0, 0.0
    for seed in range(seeds):
        rng = random.Random(seed)
        keys = [Ed25519PrivateKey.generate() for _ in range(n)]
        pubs = [k.public_key().public_bytes(Encoding.Raw, PublicFormat.Raw) for k in keys]
        steps = steps_per_peer * n
        # push: every member its own graph
        peers = [Hashgraph(pubs) for _ in range(n)]
        known: list[list] = [[] for _ in range(n)]
        created, done = {}, {}
        c0 = time.process_time()
        for i in range(n):
            e = make_event(keys[i], i, 0, b"", b"", 0)
            peers[i].insert(e, own=True)
            known[i].append(e)
            created[e.hash] = 0
        for step in range(1, steps):
            i, j = rng.sample(range(n), 2)
            for e in known[j]:
                if not peers[i].has(e.hash):
                    peers[i].insert(e)
                    known[i].append(e)
                    inserts += 1
            e = make_event(keys[i], i, len(peers[i].by_creator[i]), peers[i].heads[i], peers[j].heads[j], step)
            peers[i].insert(e, own=True)
            known[i].append(e)
            inserts += 1
            created[e.hash] = step
            common = min(len(p.order) for p in peers)
            for h in peers[0].order[len(done):common]:
                done[h] = step
        cpu += time.process_time() - c0
        lags["push"] += [done[h] - created[h] for h in done if created[h] > steps // 5]   # past the warm-up
        # relay: one graph (every event reaches every member at once)
        g = Hashgraph(pubs)
        created, done, named = {}, {}, [0] * n
        top = None
        for i in range(n):
            top = make_event(keys[i], i, 0, b"", b"", 0)
            g.insert(top, own=True)
            created[top.hash] = 0
        for step in range(1, steps):
            others = [j for j in range(n) if j != top.creator]
            rng.shuffle(others)
            others.sort(key=lambda j: named[j])
            i = rng.choice(others[:max(1, (n - 1) // 2)])
            named[i] = step
            top = make_event(keys[i], i, len(g.by_creator[i]), g.heads[i], top.hash, step)
            g.insert(top, own=True)
            created[top.hash] = step
            for h in g.order[len(done):]:
                done[h] = step
        lags["relay"] += [done[h] - created[h] for h in done if created[h] > steps // 5]
    push, relay = percentiles(lags["push"]), percentiles(lags["relay"])
    per_insert_ms = cpu * 1e3 / inserts
    verify_us = _verify_us()
    need = push["p50"] / 0.030 if push["p50"] else None
    return {"members": n, "seeds": seeds, "syncs_to_order_at_every_member": push,
            "relay_hops_to_order": relay,
            "cpu_ms_per_event_insertion": round(per_insert_ms, 4), "ed25519_verify_us": verify_us,
            "for_p50_30_ms": {"syncs_per_s_network": round(need, 0) if need else None,
                              "gossip_period_ms_per_peer": round(n / need * 1e3, 2) if need else None,
                              "event_insertions_per_s": round(need * n, 0) if need else None,
                              "cores_for_insertion_alone": round(need * n * per_insert_ms / 1e3, 2) if need else None,
                              "relay_hop_ms": round(30.0 / relay["p50"], 2) if relay["p50"] else None}}


def ledger(out_dir: str, peers: int = 7, transactions: int = 200, interval_ms: float = 20.0,
           dht_nodes: int = 64, audit_events: int = 200, gossip_sweep: bool = False, audit_repeats: int = 3) -> dict:
    """Layer 3 on loopback: consensus latency (submission to final order at every honest
    peer) clean, with one crashed peer, with one forking peer and with 10 % packet loss;
    DHT get latency and lookup rounds with 64 nodes; audit overhead per logged event
    against the blockchain-logging baseline; ZK range-proof timing."""
    import shutil
    import tempfile

    from compliance.zk import prove_at_most, verify_at_most

    from ..stats import percentiles

    tmp = Path(tempfile.mkdtemp(prefix="hfgat-ledger-"))
    try:
        conditions = [_consensus(tmp, peers, transactions, interval_ms, "clean"),
                      _consensus(tmp, peers, transactions, interval_ms, "crashed_1", crash=peers - 2),
                      _consensus(tmp, peers, transactions, interval_ms, "forking_1", fork=peers - 1),
                      _consensus(tmp, peers, transactions, interval_ms, "crashed_1_forking_1", crash=peers - 2,
                                 fork=peers - 1),
                      _consensus(tmp, peers, transactions, interval_ms, "loss_10_percent", loss_percent=10.0),
                      # as in a run: a decision now and then into an idle network (3 s apart)
                      _consensus(tmp, peers, 8, 3000.0, "sporadic"),
                      # the baseline gossip, for comparison
                      _consensus(tmp, peers, transactions, interval_ms, "clean_push_gossip", peer_cfg={"gossip": "push"})]
        dht = _dht(tmp, dht_nodes, 100)
        audit = _audit_repeated(tmp, peers, audit_events, audit_repeats)
        print("bench ledger: consensus model (in-process gossip) ...", file=sys.stderr, flush=True)
        model = consensus_model(peers)
        sweep = []
        for cfg in ({"relay_stall_ms": 4}, {"relay_stall_ms": 20}, {"gossip": "push", "busy_gossip_ms": 3},
                    {"gossip": "push", "busy_gossip_ms": 10}) if gossip_sweep else ():
            r = _consensus(tmp, peers, transactions, interval_ms, "sweep", peer_cfg=cfg)
            sweep.append({**cfg, "consensus_latency_ms": r["consensus_latency_ms"],
                          "ordered_at_every_honest_peer": r["ordered_at_every_honest_peer"],
                          "orders_agree": r["orders_agree"], "relay_counts": r["relay_counts"]})
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    prove, verify = [], []
    for v in range(20):
        t0 = time.perf_counter()
        p, _ = prove_at_most("altitude_dm", 1000 + v, 1500, 16, b"bench")
        t1 = time.perf_counter()
        verify_at_most(p, b"bench")
        verify.append((time.perf_counter() - t1) * 1e3)
        prove.append((t1 - t0) * 1e3)
    clean = conditions[0]["consensus_latency_ms"]
    p50_met, p95_met = _consensus_met(clean["p50"], clean["p95"])
    doc = {"benchmark": "ledger", "peers": peers, "decisions": transactions, "interval_ms": interval_ms,
           "consensus": conditions, "consensus_model": model, "dht": dht, "audit_overhead": audit,
           **({"gossip_sweep": sweep} if sweep else {}),
           "range_proof_16_bit_ms": {"prove": percentiles(prove), "verify": percentiles(verify),
                                     "bytes": len(p.to_bytes())},
           "targets": {
               "consensus_clean_p50_at_most_30_ms": p50_met,
               "consensus_clean_p95_at_most_50_ms": p95_met,
               "dht_get_p95_at_most_20_ms": (dht["get_ms"]["p95"] or 1e9) <= 20.0,
               "dht_lookups_within_ceil_log2_n_rounds": dht["max_rounds"] <= dht["rounds_bound_ceil_log2_n"],
               "audit_bytes_at_least_85_percent_below_blockchain": (audit["reduction"]["bytes"] or 0) >= 0.85,
               "audit_cpu_at_least_85_percent_below_blockchain": (audit["reduction"]["cpu"] or 0) >= 0.85,
               "range_proof_prove_and_verify_at_most_15_ms": max(percentiles(prove)["p95"], percentiles(verify)["p95"]) <= 15.0,
           }}
    return _write_results(doc, Path(out_dir), "ledger", _ledger_figure)


CONSENSUS_P50_MS, CONSENSUS_P95_MS = 30.0, 50.0
"""the consensus latency targets (7 peers, clean)"""


def _consensus_met(p50: float | None, p95: float | None) -> tuple[bool, bool]:
    """Whether a run's clean consensus latency meets the p50 and the p95 target."""
    return (p50 or 1e9) <= CONSENSUS_P50_MS, (p95 or 1e9) <= CONSENSUS_P95_MS


def _latency_target_lines(ax) -> None:
    ax.axhline(CONSENSUS_P50_MS, color="r", lw=0.8, ls="--",
               label=f"targets {CONSENSUS_P50_MS:.0f} / {CONSENSUS_P95_MS:.0f} ms")
    ax.axhline(CONSENSUS_P95_MS, color="r", lw=0.8)


def _speed_yardstick() -> dict:
    """What this machine does per unit of time right now, for reading a timing against:
    Ed25519 verifications through OpenSSL (the peers verify every event's signature, through
    libsodium) and a pure-Python loop (the interpreter's speed), each the best of 3 short
    runs on one core: it says how fast a core is, not how busy the other one is."""
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    key = Ed25519PrivateKey.from_private_bytes(bytes(32))
    pub, msg = key.public_key(), b"yardstick" * 20
    sig = key.sign(msg)
    best_verify = best_loop = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(300):
            pub.verify(sig, msg)
        best_verify = min(best_verify, (time.perf_counter() - t0) / 300 * 1e6)
        t0 = time.perf_counter()
        acc = 0
        for i in range(200_000):
            acc += i & 7
        best_loop = min(best_loop, (time.perf_counter() - t0) * 1e3)
    return {"ed25519_verify_us": round(best_verify, 2), "python_loop_200k_ms": round(best_loop, 2)}


class _OnCores:
    """Run what is started inside on the first ``n`` CPUs this process may use (Linux
    affinity, inherited by the processes it starts: the router and the peers), and give the
    process its CPUs back after; ``n`` None: leave the affinity alone."""

    def __init__(self, n: int | None) -> None:
        self.n, self.saved = n, None

    def __enter__(self) -> "_OnCores":
        import os

        if self.n is not None:
            self.saved = os.sched_getaffinity(0)
            os.sched_setaffinity(0, sorted(self.saved)[:self.n])
        return self

    def __exit__(self, *exc) -> None:
        import os

        if self.saved is not None:
            os.sched_setaffinity(0, self.saved)


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity where the OS has one)."""
    import os

    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def ledger_consensus_repeats(out_dir: str, peers: int = 7, repeats: int = 10, transactions: int = 200,
                             gap_s: float = 10.0, name: str = "ledger-consensus-repeats",
                             cores: tuple[int, ...] | None = None) -> dict:
    """The clean consensus condition of ``bench ledger`` ``repeats`` times, ``gap_s``
    apart, each beside a speed yardstick of the machine: how often the latency targets
    hold on this machine, and how the latency follows its speed. ``cores``: each repeat
    runs once on each of these numbers of CPUs, interleaved (the router, the peers and
    the submitting client pinned to them), to show how much of the latency is waiting
    for a core."""
    import tempfile

    t0 = time.monotonic()
    rows = []
    plan = [(i, c) for i in range(repeats) for c in (cores or (None,))]
    with tempfile.TemporaryDirectory(prefix="hfgat-ledger-", ignore_cleanup_errors=True) as d:
        tmp = Path(d)
        for k, (i, c) in enumerate(plan):
            if k:
                time.sleep(gap_s)
            speed = _speed_yardstick()
            on = "" if c is None else f", on {c} CPU{'s' if c > 1 else ''}"
            print(f"bench consensus: run {k + 1}/{len(plan)}{on} ({speed['ed25519_verify_us']} us per verify) ...",
                  file=sys.stderr, flush=True)
            with _OnCores(c):
                r = _consensus(tmp, peers, transactions, 20.0, "clean")
            lat = r["consensus_latency_ms"]
            rows.append({"run": k + 1, "at_s": round(time.monotonic() - t0, 1), **speed,
                         "cpus": usable_cpus() if c is None else c,
                         "p50_ms": lat["p50"], "p95_ms": lat["p95"], "events_per_peer": r["events_per_peer"],
                         "bridged": r["relay_counts"].get("made_bridging", 0),
                         "resent": r["relay_counts"].get("resent", 0), **r["host_cpu"],
                         "ordered_at_every_honest_peer": r["ordered_at_every_honest_peer"],
                         "orders_agree": r["orders_agree"]})
    met = [r for r in rows if all(_consensus_met(r["p50_ms"], r["p95_ms"]))]

    def corr(a: str, b: str) -> float | None:
        x = np.array([r[a] for r in rows if r[b] is not None and a in r], dtype=float)
        y = np.array([r[b] for r in rows if r[b] is not None and a in r], dtype=float)
        return round(float(np.corrcoef(x, y)[0, 1]), 3) if len(x) > 2 and x.std() > 0 and y.std() > 0 else None

    p50 = [r["p50_ms"] for r in rows if r["p50_ms"] is not None]
    doc = {"benchmark": "ledger-consensus-repeats", "peers": peers, "decisions": transactions,
           "interval_ms": 20.0, "gap_s": gap_s, "rows": rows,
           "runs_meeting_both_targets": len(met), "runs": len(rows),
           "p50_ms_median": round(float(np.median(p50)), 2) if p50 else None,
           "p50_ms_range": [round(min(p50), 2), round(max(p50), 2)] if p50 else None,
           "correlation_p50_with_verify_us": corr("ed25519_verify_us", "p50_ms"),
           "correlation_p50_with_python_loop_ms": corr("python_loop_200k_ms", "p50_ms"),
           "correlation_p50_with_events_per_peer": corr("events_per_peer", "p50_ms"),
           "correlation_p50_with_steal_percent": corr("steal_percent", "p50_ms"),
           "correlation_p95_with_steal_percent": corr("steal_percent", "p95_ms"),
           "correlation_p50_with_idle_percent": corr("idle_percent", "p50_ms"),
           "all_ordered_and_agreeing": all(r["ordered_at_every_honest_peer"] == transactions and r["orders_agree"]
                                           for r in rows),
           "wall_s": round(time.monotonic() - t0, 1),
           "targets": {"share_of_runs_with_p50_at_most_30_and_p95_at_most_50_ms":
                       round(len(met) / len(rows), 3) if rows else None}}
    if cores:
        doc["by_cpus"] = {str(c): _latency_summary([r for r in rows if r["cpus"] == c]) for c in cores}
    return _write_results(doc, Path(out_dir), name, _consensus_repeats_figure)


def _latency_summary(rows: list[dict]) -> dict:
    p50 = [r["p50_ms"] for r in rows if r["p50_ms"] is not None]
    p95 = [r["p95_ms"] for r in rows if r["p95_ms"] is not None]
    return {"runs": len(rows), "p50_ms_median": round(float(np.median(p50)), 2) if p50 else None,
            "p95_ms_median": round(float(np.median(p95)), 2) if p95 else None,
            "events_per_peer_median": round(float(np.median([r["events_per_peer"] for r in rows])), 1) if rows else None,
            "runs_meeting_both_targets": sum(all(_consensus_met(r["p50_ms"], r["p95_ms"])) for r in rows)}


def _consensus_repeats_figure(doc: dict, path: Path) -> None:
    from ..figures import pyplot

    plt = pyplot()
    fig, ax = plt.subplots(1, 3, figsize=(14, 3.8))
    rows = doc["rows"]
    groups = sorted({r.get("cpus") for r in rows}, key=lambda c: c or 0) if "by_cpus" in doc else [None]
    for c in groups:
        mine = [r for r in rows if c is None or r.get("cpus") == c]
        tag = "" if c is None else f", {c} CPU{'s' if c > 1 else ''}"
        ax[0].plot([r["run"] for r in mine], [r["p50_ms"] or 0 for r in mine], "o-", label=f"p50{tag}")
        ax[0].plot([r["run"] for r in mine], [r["p95_ms"] or 0 for r in mine], "s--", label=f"p95{tag}")
        ax[1].scatter([r["events_per_peer"] for r in mine], [r["p50_ms"] or 0 for r in mine], label=tag[2:] or None)
    _latency_target_lines(ax[0])
    ax[0].set(xlabel=f"run ({doc['gap_s']:.0f} s apart)", ylabel="ms",
              title=f"clean consensus latency, {doc['peers']} peers")
    ax[0].legend(fontsize=8)
    if len(groups) > 1:
        ax[1].legend(fontsize=8)
    ax[1].set(xlabel="events per peer (the chain's speed)", ylabel="p50 ms",
              title=f"p50 against the chain's speed (r = {doc['correlation_p50_with_events_per_peer']})")
    st = [r for r in rows if "steal_percent" in r]
    ax[2].scatter([r["steal_percent"] for r in st], [r["p95_ms"] or 0 for r in st], color="tab:red")
    ax[2].set(xlabel="CPU time stolen by the host during the run, %", ylabel="p95 ms",
              title=f"p95 against steal (r = {doc.get('correlation_p95_with_steal_percent')})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def ledger_audit_sweep(out_dir: str, peer_counts: tuple[int, ...] = (4, 7, 10), events: int = 200,
                       repeats: int = 2, name: str = "ledger-audit-peers") -> dict:
    """The audit-overhead comparison (HF-GAT's audit log against blockchain logging on
    the same relay gossip) at several numbers of ledger peers. With fewer peers than
    the DHT's k = 20, an audit record is stored at every peer, as blockchain logging
    delivers every record to every peer: the audit path saves the consensus traffic
    only, and each added peer is one more copy of every record. The issue's target is
    judged in ``bench ledger`` (7 peers); this says how the reduction moves with the
    number of peers."""
    import tempfile

    t0 = time.monotonic()
    rows = []
    with tempfile.TemporaryDirectory(prefix="hfgat-ledger-", ignore_cleanup_errors=True) as d:
        tmp = Path(d)
        for n in peer_counts:
            print(f"bench ledger-audit: {n} peers ...", file=sys.stderr, flush=True)
            r = _audit_repeated(tmp, n, events, repeats, push=False)
            rows.append({"peers": n, "per_event": r["per_event"], "reduction": r["reduction"],
                         "bytes_floor": r["bytes_floor_whole_records_at_every_peer"],
                         "reduction_per_run": r["reduction_per_run"], "complete": r["complete"], "runs": r["runs"]})
    doc = {"benchmark": "ledger-audit-peers", "events": events, "repeats": repeats, "dht_k": 20,
           "measures": "per logged event beyond an idle network of the same size; bytes: TCP bytes through the "
                       "router (received plus sent); cpu: peers and router (as bench ledger)",
           "rows": rows, "wall_s": round(time.monotonic() - t0, 1),
           "targets": {f"audit_bytes_at_least_85_percent_below_blockchain_{r['peers']}_peers":
                       (r["reduction"]["bytes"] or 0) >= 0.85 for r in rows}
           | {f"audit_cpu_at_least_85_percent_below_blockchain_{r['peers']}_peers":
              (r["reduction"]["cpu"] or 0) >= 0.85 for r in rows}}
    return _write_results(doc, Path(out_dir), name, _audit_sweep_figure)


def ledger_audit_sth_sweep(out_dir: str, intervals: tuple[float, ...] = (0.5, 1.0, 2.0, 5.0), peers: int = 7,
                           events: int = 200, repeats: int = 2, name: str = "ledger-audit-sth") -> dict:
    """The audit path's overhead against blockchain logging at several tree-head
    intervals (``PeerConfig.sth_interval_s``), beside how long a critical event then
    waits for its audit record (intake at its peer to stored in the DHT). Each repeat: a
    fresh idle network, a fresh blockchain-logging network (neither depends on the
    interval: no entry, no tree head), then the audit path at each interval, interleaved.
    The issue's target is judged in ``bench ledger`` at the default interval; this says
    what the interval trades."""
    import tempfile

    from ledger.peer import STH_INTERVAL_S

    t0 = time.monotonic()
    subs = _audit_submissions(events)
    runs = []
    with tempfile.TemporaryDirectory(prefix="hfgat-ledger-", ignore_cleanup_errors=True) as d:
        tmp = Path(d)
        for i in range(repeats):
            print(f"bench ledger-audit: tree-head intervals, repeat {i + 1}/{repeats} ...", file=sys.stderr, flush=True)
            idle, bc = _audit_mode(tmp, peers, "idle", subs), _audit_mode(tmp, peers, "blockchain", subs)
            b = _audit_per_event(bc, idle, events)
            for x in intervals:
                hf = _audit_mode(tmp, peers, "hfgat", subs, x)
                a = _audit_per_event(hf, idle, events)
                runs.append({"repeat": i + 1, "sth_interval_s": x, "hfgat": a, "blockchain": b,
                             "reduction": _audit_reduction(a, b), "record_delay_ms": hf["record_delay_ms"],
                             "complete": sum(hf["logged"]) == events and hf["audit_records_stored"] == events})
    rows = []
    for x in intervals:
        mine = [r for r in runs if r["sth_interval_s"] == x]
        keys = [k for k in ("bytes", "cpu_ms") if all(k in r["hfgat"] and k in r["blockchain"] for r in mine)]
        pe = {m: {k: round(sum(r[m][k] for r in mine) / len(mine), 3) for k in keys} for m in ("hfgat", "blockchain")}
        red = _audit_reduction(pe["hfgat"], pe["blockchain"])
        rows.append({"sth_interval_s": x, "per_event": pe,
                     "reduction": {k: red[k] for k in ("bytes", "cpu") if red[k] is not None},
                     "record_delay_ms": {"p50_mean": _mean_of(r["record_delay_ms"]["p50"] for r in mine),
                                         "p95_max": max((r["record_delay_ms"]["p95"] or 0) for r in mine)},
                     "complete": all(r["complete"] for r in mine)})
    doc = {"benchmark": "ledger-audit-sth", "peers": peers, "events": events, "repeats": repeats,
           "measures": "per logged event beyond an idle network (as bench ledger): bytes through the router, "
                       "CPU of the peers and the router; record delay: from a critical event's intake at its "
                       "peer to its audit record stored in the DHT (co-signed tree head and inclusion proof)",
           "default_sth_interval_s": STH_INTERVAL_S, "rows": rows, "runs": runs,
           "wall_s": round(time.monotonic() - t0, 1),
           "targets": {f"audit_{what}_at_least_85_percent_below_blockchain_at_{r['sth_interval_s']:g}_s":
                       (r["reduction"].get(what) or 0) >= 0.85 for r in rows for what in ("bytes", "cpu")}}
    return _write_results(doc, Path(out_dir), name, _audit_sth_figure)


def _audit_sth_figure(doc: dict, path: Path) -> None:
    from ..figures import pyplot

    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    x = [r["sth_interval_s"] for r in doc["rows"]]
    for what, style in (("bytes", "o-"), ("cpu", "s-")):
        ax[0].plot(x, [100 * r["reduction"].get(what, 0) for r in doc["rows"]], style, label=what)
    ax[0].axhline(85, color="r", lw=0.8, ls="--", label="target 85 %")
    ax[0].axvline(doc["default_sth_interval_s"], color="grey", lw=0.8, ls=":", label="default interval")
    ax[0].set(xlabel="tree-head interval, s", ylabel="% below blockchain logging", xscale="log",
              title=f"audit overhead reduction, {doc['peers']} peers")
    ax[0].legend(fontsize=8)
    ax[1].plot(x, [r["record_delay_ms"]["p50_mean"] or 0 for r in doc["rows"]], "o-", label="p50")
    ax[1].plot(x, [r["record_delay_ms"]["p95_max"] or 0 for r in doc["rows"]], "s--", label="p95 (worst run)")
    ax[1].set(xlabel="tree-head interval, s", ylabel="ms", xscale="log",
              title="critical event to its audit record stored")
    ax[1].legend(fontsize=8)
    for a in ax:
        a.set_xticks(x, [f"{v:g}" for v in x])
        a.minorticks_off()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _audit_sweep_figure(doc: dict, path: Path) -> None:
    from ..figures import pyplot

    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    n = [r["peers"] for r in doc["rows"]]
    for mode, style in (("hfgat", "o-"), ("blockchain", "s--")):
        ax[0].plot(n, [r["per_event"][mode].get("bytes", 0) / 1000 for r in doc["rows"]], style, label=mode)
    if all("bytes_floor" in r for r in doc["rows"]):
        ax[0].plot(n, [r["bytes_floor"]["bytes_per_event"] / 1000 for r in doc["rows"]], ":", color="grey",
                   label="floor: every peer gets each submission")
        ax[0].plot(n, [0.15 * r["per_event"]["blockchain"].get("bytes", 0) / 1000 for r in doc["rows"]], "-.",
                   color="r", lw=0.8, label="target: 15 % of blockchain logging")
    ax[0].set(xlabel="ledger peers", ylabel="kB on the wire per logged event", yscale="log",
              title="bytes per logged event")
    ax[0].legend(fontsize=8)
    for what, style in (("bytes", "o-"), ("cpu", "s-")):
        ax[1].plot(n, [100 * (r["reduction"][what] or 0) for r in doc["rows"]], style, label=what)
    ax[1].axhline(85, color="r", lw=0.8, ls="--", label="target 85 %")
    ax[1].set(xlabel="ledger peers", ylabel="% below blockchain logging", title="audit overhead reduction")
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _seed_list(seeds) -> str:
    """Seeds for a title: runs of consecutive ones as ranges (1-15, 20)."""
    out, run = [], []
    for s in sorted(seeds):
        if run and s != run[-1] + 1:
            out.append(run)
            run = []
        run.append(s)
    if run:
        out.append(run)
    return ", ".join(f"{r[0]}-{r[-1]}" if len(r) > 2 else ", ".join(map(str, r)) for r in out)


def _ledger_figure(doc: dict, path: Path) -> None:
    from ..figures import pyplot

    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(11, 3.8))
    rows = [c for c in doc["consensus"] if "consensus_latency_ms" in c]
    names = [c["condition"].replace("_", " ") for c in rows]
    x = range(len(rows))
    ax[0].bar([i - 0.2 for i in x], [c["consensus_latency_ms"]["p50"] or 0 for c in rows], 0.4, label="p50")
    ax[0].bar([i + 0.2 for i in x], [c["consensus_latency_ms"]["p95"] or 0 for c in rows], 0.4, label="p95")
    _latency_target_lines(ax[0])
    ax[0].set_xticks(list(x), names, rotation=20, fontsize=8)
    ax[0].set(ylabel="ms (log)", yscale="log", title=f"consensus latency, {doc['peers']} peers")
    ax[0].legend(fontsize=8)
    pe = doc["audit_overhead"]["per_event"]
    modes = [m for m in ("hfgat", "blockchain", "blockchain_push") if m in pe]
    colors = {"hfgat": "tab:blue", "blockchain": "tab:gray", "blockchain_push": "silver"}
    labels = {"hfgat": "HF-GAT", "blockchain": "blockchain", "blockchain_push": "blockchain\npush gossip"}
    k = len(modes)
    ax[1].bar(range(k), [pe[m].get("bytes", pe[m].get("bytes_sent", 0)) / 1000 for m in modes],
              color=[colors[m] for m in modes])
    ax2 = ax[1].twinx()
    ax2.bar(range(k + 1, 2 * k + 1), [pe[m]["cpu_ms"] for m in modes], color=[colors[m] for m in modes])
    ax[1].set_xticks(list(range(k)) + list(range(k + 1, 2 * k + 1)),
                     [f"{labels[m]}\nkB" for m in modes] + [f"{labels[m]}\nCPU ms" for m in modes], fontsize=7)
    ax[1].set(ylabel="kB on the wire per logged event", title="audit overhead per logged event")
    ax2.set_ylabel("CPU ms per logged event")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
