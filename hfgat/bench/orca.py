"""``hfgat bench orca-sweep``: a fair ORCA for this world (issue 21). Its radius margin and
time horizon are swept on training seeds, in the in-process world core (the world's
dynamics, its first-order lag and acceleration limit, its sensing and position noise,
and each UAV's own track table, as deployed), and the best setting is kept: fewest
collisions, then most successes, then the shortest mean time to goal."""

from __future__ import annotations

import itertools
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..metrics import mission_score
from .harness import write_results

SCENARIOS = (("swap", 30, 40.0), ("crossing", 30, 45.0))


def fly_world(scenario: str, n: int, seed: int, configure, duration: float | None = None, prepare=None,
              on_action=None):
    """One mission in process, every UAV an ``agents.agent.Agent`` whose config
    ``configure(AgentConfig) -> AgentConfig`` sets (the scenario file's duration unless
    ``duration``); ``prepare(agents)`` before the first tick, ``on_action(action)`` after
    each decision. The world at the mission's end (its results and trajectory)."""
    from agents.agent import Agent, AgentConfig
    from agents.controller import ControllerParams
    from sim_world import spec as world_spec
    from sim_world.world import World

    spec = world_spec.load(scenario, {"uavs": n, "seed": seed} | ({} if duration is None else {"duration": duration}))
    w = World(spec)
    cp = ControllerParams(cruise_speed=w.sc.cruise_speed, v_max=spec.dynamics.v_max, planar=w.sc.planar)
    boxes = tuple(map(tuple, w.sc.boxes))
    agents = [Agent(configure(AgentConfig(run="sweep", uav=i, connect=(), seed=seed, boxes=boxes, controller=cp,
                                          n_uavs=n))) for i in range(n)]
    if prepare is not None:
        prepare(agents)
    while not w.done():
        for o in w.observations():
            act = agents[o.uav].decide(o)
            if on_action is not None:
                on_action(act)
            w.apply_action(act)
        w.advance_tick()
    return w


def fly(scenario: str, n: int, duration: float, seed: int, configure) -> list[dict]:
    """``fly_world`` for ``duration`` s: the world's per-UAV results."""
    return fly_world(scenario, n, seed, configure, duration).uav_results()


def sweep_means(cells: list[dict]) -> dict:
    """One setting of a sweep: its missions (``cells``) and their mean collision rate,
    success rate and time to goal."""
    tg = [c["mean_time_to_goal_s"] for c in cells if c["mean_time_to_goal_s"] is not None]
    return {"cells": cells, "collision_rate": float(np.mean([c["collision_rate"] for c in cells])),
            "success_rate": float(np.mean([c["success_rate"] for c in cells])),
            "mean_time_to_goal_s": float(np.mean(tg)) if tg else None}


def orca_sweep(out_dir: str, margins=(0.25, 0.5, 1.0, 1.5), horizons=(3.0, 5.0, 8.0), seeds=(1, 2),
               scenarios=SCENARIOS) -> dict:
    from agents.orca import OrcaParams

    rows = []
    grid = list(itertools.product(margins, horizons))
    for k, (m, h) in enumerate(grid):
        cells = []
        for (scenario, n, duration), seed in itertools.product(scenarios, seeds):
            t0 = time.monotonic()
            res = fly(scenario, n, duration, seed,
                      lambda c: replace(c, stack="orca", orca=OrcaParams(margin=m, time_horizon=h)))
            cells.append({"scenario": scenario, "uavs": n, "seed": seed, **mission_score(res),
                          "wall_s": round(time.monotonic() - t0, 1)})
        row = {"margin_m": m, "time_horizon_s": h, **sweep_means(cells)}
        rows.append(row)
        print(f"bench orca-sweep [{k + 1}/{len(grid)}] margin {m} m, horizon {h} s: collisions "
              f"{row['collision_rate']:.3f}, success {row['success_rate']:.3f}, time to goal "
              f"{row['mean_time_to_goal_s']}", file=sys.stderr, flush=True)
    best = min(rows, key=lambda r: (r["collision_rate"], -r["success_rate"], r["mean_time_to_goal_s"] or 1e9))
    doc = {"benchmark": "orca-sweep", "clock": "in-process world core, lockstep",
           "scenarios": [{"scenario": s, "uavs": n, "duration_s": d} for s, n, d in scenarios],
           "training_seeds": list(seeds), "rows": rows,
           "best": {"margin_m": best["margin_m"], "time_horizon_s": best["time_horizon_s"]},
           "shipped": {"margin_m": OrcaParams().margin, "time_horizon_s": OrcaParams().time_horizon},
           "targets": {"best_is_collision_free_on_the_training_seeds": best["collision_rate"] == 0.0,
                       "shipped_is_the_best": (OrcaParams().margin, OrcaParams().time_horizon)
                       == (best["margin_m"], best["time_horizon_s"])}}
    return write_results(doc, Path(out_dir), "orca-sweep", _figure)


def _figure(doc: dict, path: Path) -> None:
    from ..figures import pyplot

    plt = pyplot()
    margins = sorted({r["margin_m"] for r in doc["rows"]})
    horizons = sorted({r["time_horizon_s"] for r in doc["rows"]})
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    for key, a, title in (("collision_rate", ax[0], "collision rate"), ("mean_time_to_goal_s", ax[1], "mean time to goal (s)")):
        for m in margins:
            rows = sorted((r for r in doc["rows"] if r["margin_m"] == m), key=lambda r: r["time_horizon_s"])
            a.plot([r["time_horizon_s"] for r in rows], [r[key] for r in rows], "o-", label=f"margin {m} m")
        a.set(xlabel="ORCA time horizon (s)", title=title, xticks=horizons)
        a.legend(fontsize=8)
    fig.suptitle(f"ORCA on training seeds {doc['training_seeds']}; best: margin {doc['best']['margin_m']} m, "
                 f"horizon {doc['best']['time_horizon_s']} s", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
