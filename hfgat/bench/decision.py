"""``hfgat bench decision``: a UAV's CPU per decision with the decision's numpy layers
(``agents.tgat.FastBlock``) and with torch's, and whether they fly the same mission.

Each cell is flown twice in the in-process world core (the world's dynamics, sensing and
radio; every UAV an ``agents.agent.Agent`` with the hfgat stack, shield off, no federated
learning), once per implementation, on one seed. Per implementation: the thread CPU time
of each ``Agent.decide`` (what one board core spends: perception, both layers, the policy
head, the radio report), p50/p95/p99; and whether the two trajectories are identical
(every UAV's position at every tick).
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..metrics import mission_score
from ..stats import percentiles
from .harness import write_results


def _fly(scenario: str, n: int, seed: int, fast: bool) -> tuple[np.ndarray, dict, list[float]]:
    """(trajectory (ticks, n, 3), mission score, CPU ms per decision) of one mission."""
    import torch

    from .orca import fly_world

    torch.set_num_threads(1)
    cpu: list[float] = []

    def torch_layers(agents):
        for a in agents:
            a.policy.blocks = {}            # torch's layers, as training uses them

    w = fly_world(scenario, n, seed, lambda c: replace(c, run="bench-decision", stack="hfgat"),
                  prepare=None if fast else torch_layers, on_action=lambda act: cpu.append(act.compute_ms))
    return np.asarray(w.trajectory), mission_score(w.uav_results()), cpu


def decision(out_dir: str, cells=(("swap", 30), ("crossing", 30)), seed: int = 901) -> dict:
    rows = []
    for scenario, n in cells:
        got = {}
        for impl, fast in (("numpy", True), ("torch", False)):
            print(f"bench decision: {scenario} {n}, seed {seed}, {impl} layers ...", file=sys.stderr, flush=True)
            got[impl] = _fly(scenario, n, seed, fast)
        (ta, sa, ca), (tb, sb, cb) = got["numpy"], got["torch"]
        same = ta.shape == tb.shape and bool(np.array_equal(ta, tb))
        pa, pb = percentiles(ca), percentiles(cb)
        rows.append({"scenario": scenario, "uavs": n, "seed": seed, "identical_trajectories": same,
                     "max_position_difference_m": float(np.abs(ta - tb).max()) if ta.shape == tb.shape else None,
                     "numpy": {"cpu_ms_per_decision": pa, **sa}, "torch": {"cpu_ms_per_decision": pb, **sb},
                     "p95_ratio_numpy_to_torch": round(pa["p95"] / pb["p95"], 3) if pa["p95"] and pb["p95"] else None})
    doc = {"benchmark": "decision", "clock": "thread CPU time per Agent.decide, in-process world core, lockstep",
           "stack": "hfgat, shield off, no federated learning", "rows": rows,
           "targets": {f"{r['scenario']}-{r['uavs']}_identical_trajectories": r["identical_trajectories"] for r in rows}
           | {f"{r['scenario']}-{r['uavs']}_p95_at_most_6_ms": r["numpy"]["cpu_ms_per_decision"]["p95"] <= 6.0
              for r in rows}}
    return write_results(doc, Path(out_dir), "decision", _figure)


def _figure(doc: dict, path: Path) -> None:
    from ..figures import pyplot

    plt = pyplot()
    rows = doc["rows"]
    fig, ax = plt.subplots(figsize=(7, 3.6))
    x = np.arange(len(rows))
    for k, (impl, q) in enumerate((("numpy", "p50"), ("numpy", "p95"), ("torch", "p50"), ("torch", "p95"))):
        ax.bar(x + k * 0.2 - 0.3, [r[impl]["cpu_ms_per_decision"][q] for r in rows], 0.2, label=f"{impl} layers, {q}")
    ax.set(xticks=x, xticklabels=[f"{r['scenario']}-{r['uavs']}\n(same flight: {r['identical_trajectories']})"
                                  for r in rows], ylabel="CPU ms per decision")
    ax.axhline(6.0, color="grey", ls=":", lw=1)
    ax.legend(fontsize=8)
    fig.suptitle(f"one UAV's decision, thread CPU time, seed {rows[0]['seed'] if rows else ''}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
