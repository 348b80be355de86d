"""``hfgat bench fear-sweep``: how a uniformly more fearful danger network flies (issue 21).

Federated parts that lost goals on crossing rated every neighbour a little more dangerous,
a harmless one too (docs/design-policy.md, "Why goals are lost on crossing"). Here that
drift is made on purpose: the shipped model's federated part (the danger network's last
layer) has its bias raised by each shift, every UAV flies it with the shield off and no
federated learning, in the in-process world core (``bench.orca.fly_world``). Each shift's
row gives what ``hfgat bench probe`` reads for that part (a head-on and an abeam neighbour)
and the missions' collisions, success and time to goal. A decision rule robust to that
drift keeps its success as the shift grows.
"""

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
from .orca import fly_world, sweep_means

SUCCESS_KEPT_WITHIN = 0.03
"""the target: success at every shift within this of the unshifted model's"""


def _shifted(delta: float):
    """A ``prepare`` hook for ``fly_world``: each distinct federated part's bias + delta."""
    def prepare(agents) -> None:
        import torch

        seen = set()
        for a in agents:
            head = a.policy.model.policy.danger[-1]
            if id(head) not in seen:
                seen.add(id(head))
                with torch.no_grad():
                    head.bias.add_(delta)
    return prepare


def fear_sweep(out_dir: str, shifts=(0.0, 1.0, 2.0), seeds=(901, 902, 903), cells=(("crossing", 30),),
               danger_gate_m: float | None = None) -> dict:
    """``danger_gate_m``: fly with ``agents.policy.FastHead.gate_m`` (None: the shipped rule)."""
    import torch

    from agents.agent import DEFAULT_CHECKPOINT

    from .probe import Prober

    torch.set_num_threads(1)
    prober = Prober()
    rows = []
    for k, delta in enumerate(shifts):
        theta = prober.shipped.astype(np.float32)
        theta[-1] += delta
        probe = prober.probe(theta)
        runs = []
        for (scenario, n), seed in itertools.product(cells, seeds):
            t0 = time.monotonic()
            w = fly_world(scenario, n, seed, lambda c: replace(c, run="bench-fear", stack="hfgat", shield=False,
                                                        danger_gate_m=danger_gate_m),
                          prepare=_shifted(delta))
            runs.append({"scenario": scenario, "uavs": n, "seed": seed, **mission_score(w.uav_results()),
                         "wall_s": round(time.monotonic() - t0, 1)})
            print(f"bench fear-sweep [{k + 1}/{len(shifts)}] shift {delta:g}, {scenario} {n} seed {seed}: "
                  f"success {runs[-1]['success_rate']:.3f}, collisions {runs[-1]['collision_rate']:.3f}",
                  file=sys.stderr, flush=True)
        rows.append({"bias_shift": delta, "probe": probe, **sweep_means(runs)})
    base = next((r for r in rows if r["bias_shift"] == 0.0), None)
    doc = {"benchmark": "fear-sweep", "clock": "in-process world core, lockstep, shield off, no federated learning",
           "checkpoint_sha256": hashlib.sha256(Path(DEFAULT_CHECKPOINT).read_bytes()).hexdigest(),
           "what": "the shipped model with its federated part's bias raised by bias_shift: every pair's danger "
                   "logit up by that much",
           "danger_gate_m": danger_gate_m,
           "cells": [{"scenario": s, "uavs": n} for s, n in cells], "seeds": list(seeds), "rows": rows,
           "targets": {} if base is None else {
               f"success_within_{SUCCESS_KEPT_WITHIN:g}_of_the_unshifted_at_every_shift":
                   all(r["success_rate"] >= base["success_rate"] - SUCCESS_KEPT_WITHIN for r in rows),
               "no_collision_at_any_shift": all(r["collision_rate"] == 0.0 for r in rows)}}
    name = "fear-sweep" if danger_gate_m is None else f"fear-sweep-gate-{danger_gate_m:g}m"
    return write_results(doc, Path(out_dir), name, _figure)


def _figure(doc: dict, path: Path) -> None:
    from ..figures import pyplot

    plt = pyplot()
    rows = sorted(doc["rows"], key=lambda r: r["bias_shift"])
    x = [r["bias_shift"] for r in rows]
    fig, ax = plt.subplots(1, 3, figsize=(12, 3.6))
    ax[0].semilogy(x, [max(r["probe"]["abeam"]["danger_straight"], 1e-5) for r in rows], "o-", label="abeam, straight")
    ax[0].semilogy(x, [max(r["probe"]["head-on"]["danger_least"], 1e-5) for r in rows], "s-", label="head-on, least")
    ax[0].set(xlabel="bias shift", title="what the probe reads")
    ax[0].legend(fontsize=8)
    for a, key, title in zip(ax[1:], ("success_rate", "mean_time_to_goal_s"), ("success rate", "mean time to goal (s)")):
        for c in doc["cells"]:
            a.plot(x, [np.mean([m[key] for m in r["cells"] if m["scenario"] == c["scenario"] and m["uavs"] == c["uavs"]
                                and m[key] is not None] or [np.nan]) for r in rows], "o-",
                   label=f"{c['scenario']} {c['uavs']}")
        a.set(xlabel="bias shift", title=title)
        a.legend(fontsize=8)
    gate = "" if doc.get("danger_gate_m") is None else f", danger counted below {doc['danger_gate_m']:g} m"
    fig.suptitle(f"the shipped model made uniformly more fearful, shield off{gate}; seeds {doc['seeds']}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
