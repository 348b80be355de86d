"""The swarm benchmarks: lockstep runs of 10..500 UAV processes (``bench scale``), realtime
latency and CPU per role against swarm size (``bench realtime``, over the messaging floor
of one Zenoh client), and agent compute per decision in one process (``bench layers``).
Timings are of this machine at the time of the run; compare ratios within one run, not
across machines."""

from __future__ import annotations

import json
import os
import platform
import socket
import subprocess
import sys
import time
from pathlib import Path

import zenoh

from agents.controller import ControllerParams
from sim_world import spec as world_spec
from sim_world.world import World

from ..figures import pyplot
from ..proc import child_env
from ..run_options import RunOptions
from ..stats import percentiles
from ..zconf import client_config
from .harness import fly, save_json, write_results


def _run(tmp: Path, scenario: str, n: int, duration: float, clock: str, seed: int = 1, stack: str = "hfgat") -> dict:
    out = tmp / f"{scenario}-{n}-{clock}-{stack}"
    res = fly(RunOptions(scenario, n, duration, seed, clock, True, str(out), quiet=True, figures=False,
                              stack=stack))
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
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform()},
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
    return write_results(doc, out, "scale" if stack == "hfgat" else f"scale-{stack}", _figure)


def _figure(doc: dict, path: Path) -> None:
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
from hfgat.proc import cpu_s, inbox
ep, n = sys.argv[1], int(sys.argv[2])
with zenoh.open(client_config([ep])) as s:
    q = inbox()                 # what a UAV's receive loop pays per message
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
    return write_results(doc, out, "realtime", _realtime_figure)


def _realtime_figure(doc: dict, path: Path) -> None:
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

    torch.set_num_threads(1)
    spec = world_spec.load("urban", {"uavs": n_uavs, "seed": 4})
    w = World(spec)
    cp = ControllerParams(cruise_speed=w.sc.cruise_speed, v_max=spec.dynamics.v_max, planar=w.sc.planar)
    boxes = tuple(map(tuple, w.sc.boxes))
    agents = [Agent(AgentConfig(run="bench", uav=i, connect=(), seed=4, boxes=boxes, controller=cp, avoid=True,
                                       stack="hfgat", n_uavs=n_uavs, checkpoint=checkpoint))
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
           "targets": {"layer1_p95_at_most_2_ms": _at_most(percentiles(l1)["p95"], 2.0),
                       "layers_1_and_2_p95_at_most_5_ms": _at_most(percentiles(l12)["p95"], 5.0)}}
    save_json(doc, Path(out_dir), "layers")
    print(json.dumps(doc, indent=1))
    return doc


def _at_most(value, target: float):
    """value <= target, or None when nothing was measured (no UAV had a neighbour)."""
    return None if value is None else value <= target
