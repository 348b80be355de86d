"""Benchmarks that write JSON (and a PNG beside it). Timings are of this machine at the
time of the run; compare ratios within one run, not across machines."""

from __future__ import annotations

import json
import platform
import sys
import time
from pathlib import Path

from .launcher import Launcher, RunOptions


def _run(tmp: Path, scenario: str, n: int, duration: float, clock: str, seed: int = 1) -> dict:
    out = tmp / f"{scenario}-{n}-{clock}"
    res = Launcher(RunOptions(scenario, n, duration, seed, clock, True, str(out), quiet=True, figures=False)).run()
    return {
        "uavs": n,
        "clock": clock,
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
        "process_deaths": len(res["process_deaths"]),
        "missed_deadlines": res["missed_deadlines"],
        "collision_rate": res["collision_rate"],
        "end_reason": res["end_reason"],
        "results": str(out / "results.json"),
    }


def scale(sizes: list[int], duration: float, scenario: str, realtime_uavs: int, out_dir: str) -> dict:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs_dir = out / "scale-runs"
    rows = []
    for n in sizes:
        t0 = time.monotonic()
        print(f"bench scale: {n} UAV processes, lockstep, {duration:.0f} s simulated ...", file=sys.stderr, flush=True)
        rows.append(_run(runs_dir, scenario, n, duration, "lockstep"))
        r = rows[-1]
        print(f"  {time.monotonic() - t0:.0f} s: {r['wall_s_per_sim_s']} wall s/sim s, PSS/UAV {r['uav_pss_mb']['mean']} MB, "
              f"{r['messages_per_uav_per_s']} msg/UAV/s", file=sys.stderr, flush=True)
    realtime = None
    if realtime_uavs:
        print(f"bench scale: {realtime_uavs} UAV processes, realtime ...", file=sys.stderr, flush=True)
        realtime = _run(runs_dir, scenario, realtime_uavs, duration, "realtime")
    msg = {r["uavs"]: r["messages_per_uav_per_s"] for r in rows}
    mid = [v for n, v in msg.items() if n >= 50]
    spread = (max(mid) - min(mid)) / min(mid) if len(mid) > 1 else 0.0
    largest = max(rows, key=lambda r: r["uavs"])
    doc = {
        "benchmark": "scale",
        "scenario": scenario,
        "duration_s": duration,
        "machine": {"python": platform.python_version(), "cpus": __import__("os").cpu_count(), "platform": platform.platform()},
        "lockstep": rows,
        "realtime": realtime,
        "targets": {
            "largest_run_uavs": largest["uavs"],
            "largest_run_distinct_pids": largest["distinct_uav_pids"],
            "max_uav_pss_mb": max(r["uav_pss_mb"]["max"] for r in rows),
            "uav_pss_at_most_25_mb": all(r["uav_pss_mb"]["max"] <= 25.0 for r in rows),
            "messages_per_uav_spread_50_to_max": round(spread, 4),
            "messages_within_20_percent": spread <= 0.2,
            "realtime_end_to_end_p95_ms": realtime["end_to_end_ms"]["p95"] if realtime else None,
            "realtime_p95_at_most_20_ms": (realtime["end_to_end_ms"]["p95"] <= 20.0) if realtime else None,
        },
    }
    (out / "scale.json").write_text(json.dumps(doc, indent=1))
    _figure(doc, out / "scale.png")
    print(json.dumps(doc["targets"], indent=1))
    print(f"wrote {out / 'scale.json'} and {out / 'scale.png'}")
    return doc


def _figure(doc: dict, path: Path) -> None:
    from .figures import _plt

    plt = _plt()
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
