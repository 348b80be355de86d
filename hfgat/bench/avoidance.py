"""``hfgat bench avoidance``: collision and success rates of real multi-process runs, urban
(clean and under radio faults) and planar beside ORCA and the geometric controller."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ..figures import pyplot
from ..run_options import RunOptions
from .harness import fly, save_json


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
        res = fly(RunOptions(scenario, n, duration, seed, "lockstep", True, str(runs_dir / name), quiet=True,
                                  figures=False, stack=stack, overrides=overrides, fl=False))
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
    save_json(doc, out, "avoidance")
    _avoid_figure(doc, out / "avoidance.png")
    print(json.dumps({"planar_side_by_side": side, "urban": urban, "targets": doc["targets"]}, indent=1))
    return doc


def _avoid_figure(doc: dict, path: Path) -> None:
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
