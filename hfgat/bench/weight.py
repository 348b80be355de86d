"""``hfgat bench weight-sweep``: the danger's weight in the learned cost (issue 21),
cost(c) = pref(c) + W * sum_j danger(c, j), swept on tuning seeds that neither training
(``hfgat train --seed 0`` flies 0-21 and 10 000 and up) nor ``hfgat bench policy``
(901-905) uses. The weight is a flight parameter: training fits the danger and the
preference separately, so the trade between them is chosen here, on the shipped
checkpoint, in the in-process world core as deployed (``bench.orca.fly``: each UAV's
``Agent.decide``, its radio broadcasts and track table). The best (``choose``): of the
weights at and above which no swept weight collided, the one of most successes, then of
the shortest mean time to goal."""

from __future__ import annotations

import hashlib
import itertools
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..metrics import mission_score
from .harness import write_results
from .orca import fly, sweep_means
from .policy import cell_duration

SCENARIOS = (("swap", 30, 30.0), ("crossing", 30, 40.0))
TUNING_SEEDS = (3, 4)


def weight_sweep(out_dir: str, weights=(8.0, 4.0, 2.0), seeds=TUNING_SEEDS, scenarios=SCENARIOS) -> dict:
    """Fly every weight on every (scenario, uavs, duration) of ``scenarios`` and seed; a
    duration of None is the seed's ``bench.policy.cell_duration``."""
    from agents.agent import DEFAULT_CHECKPOINT
    from agents.policy import W_SEP

    rows = []
    for k, wt in enumerate(weights):
        cells = []
        for (scenario, n, duration), seed in itertools.product(scenarios, seeds):
            t0 = time.monotonic()
            res = fly(scenario, n, duration or cell_duration(scenario, n, seed), seed,
                      lambda c: replace(c, stack="hfgat", danger_weight=wt))
            cells.append({"scenario": scenario, "uavs": n, "seed": seed, **mission_score(res),
                          "wall_s": round(time.monotonic() - t0, 1)})
        row = {"danger_weight": wt, **sweep_means(cells)}
        rows.append(row)
        print(f"bench weight-sweep [{k + 1}/{len(weights)}] weight {wt}: collisions {row['collision_rate']:.3f}, "
              f"success {row['success_rate']:.3f}, time to goal {row['mean_time_to_goal_s']}", file=sys.stderr,
              flush=True)
    best = choose(rows)
    doc = {"benchmark": "weight-sweep", "clock": "in-process world core, lockstep",
           "checkpoint_sha256": hashlib.sha256(Path(DEFAULT_CHECKPOINT).read_bytes()).hexdigest(),
           "scenarios": [{"scenario": s, "uavs": n, "duration_s": d or "per seed, as bench policy flies it"}
                         for s, n, d in scenarios],
           "tuning_seeds": list(seeds), "rows": rows, "best_rule": BEST_RULE,
           "best": {"danger_weight": best["danger_weight"]},
           "shipped": {"danger_weight": W_SEP},
           "targets": {"best_is_collision_free_on_the_tuning_seeds": best["collision_rate"] == 0.0,
                       "shipped_is_the_best": W_SEP == best["danger_weight"]}}
    return write_results(doc, Path(out_dir), "weight-sweep", _figure)


BEST_RULE = ("of the weights at and above which no swept weight collided on the tuning seeds, the one of most "
             "successes, then of the shortest mean time to goal (else the fewest collisions)")


def choose(rows: list[dict]) -> dict:
    """The row of the weight to fly (BEST_RULE). Safety is asked of every weight above the
    one chosen, not of that one alone: on a few seeds a collision-free weight just below a
    colliding one is luck (a sweep found 4 clean, 5 colliding, and 4 then collided on an
    unseen seed)."""
    def key(r):
        return -r["success_rate"], r["mean_time_to_goal_s"] or 1e9

    safe = []
    for r in sorted(rows, key=lambda r: -r["danger_weight"]):
        if r["collision_rate"] > 0:
            break
        safe.append(r)
    if safe:
        return min(safe, key=key)
    return min(rows, key=lambda r: (r["collision_rate"], *key(r)))


def _figure(doc: dict, path: Path) -> None:
    from ..figures import pyplot

    plt = pyplot()
    rows = sorted(doc["rows"], key=lambda r: r["danger_weight"])
    w = [r["danger_weight"] for r in rows]
    fig, ax = plt.subplots(1, 3, figsize=(12, 3.6))
    for a, key, title in zip(ax, ("collision_rate", "success_rate", "mean_time_to_goal_s"),
                             ("collision rate", "success rate", "mean time to goal (s)")):
        for scen, n in sorted({(c["scenario"], c["uavs"]) for r in rows for c in r["cells"]}):
            a.plot(w, [np.mean([c[key] for c in r["cells"] if (c["scenario"], c["uavs"]) == (scen, n)
                                and c[key] is not None] or [np.nan]) for r in rows], "o-", label=f"{scen} {n}")
        a.set(xlabel="danger weight W", title=title, xscale="log")
        a.set_xticks(w, [f"{x:g}" for x in w])
        a.set_xticks([], minor=True)
        a.legend(fontsize=8)
    fig.suptitle(f"learned cost pref + W * sum danger, tuning seeds {doc['tuning_seeds']}; best W = "
                 f"{doc['best']['danger_weight']:g}, shipped {doc['shipped']['danger_weight']:g}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
