"""``hfgat bench fear-sweep``: how a uniformly more fearful danger network flies (issue 21).

Federated parts that lost goals on crossing rated every neighbour a little more dangerous,
a harmless one too (docs/design-policy.md, "Why goals are lost on crossing"). Here that
drift is made on purpose: the shipped model's federated part (the danger network's last
layer) has its bias raised by each shift, every UAV flies it with the shield off and no
federated learning, in the in-process world core (``bench.orca.fly_world``). Each shift's
row gives what ``hfgat bench probe`` reads for that part (a head-on and an abeam neighbour)
and the missions' collisions, success and time to goal. A decision rule robust to that
drift keeps its success as the shift grows.

With ``radius`` the parts flown are instead the two ends of the trust region
(``fedmath.aggregate.TRUST_RADIUS``) along the direction that moves the held-out pairs'
mean danger logit most: the most fearful and the most fearless parts within it *on
average over those pairs* (a single pair's logit can move more, up to r |(z, 1)|, in its
own direction). Every row gives that mean logit shift (for a bias shift, the shift itself).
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


def _moved(delta: np.ndarray):
    """A ``prepare`` hook for ``fly_world``: each distinct federated part + delta (weights,
    then bias)."""
    def prepare(agents) -> None:
        import torch

        seen = set()
        for a in agents:
            head = a.policy.model.policy.danger[-1]
            if id(head) not in seen:
                seen.add(id(head))
                with torch.no_grad():
                    head.weight.add_(torch.from_numpy(delta[:-1].astype(np.float32)).reshape(head.weight.shape))
                    head.bias.add_(float(delta[-1]))
    return prepare


def fear_direction(zbar: np.ndarray) -> np.ndarray:
    """The unit move of the federated part (w, b) that raises the mean logit w z + b of
    pairs whose hidden layers average ``zbar`` (HIDDEN,) most: (zbar, 1), normalised.
    Along it, radius r shifts that mean by r |(zbar, 1)|."""
    u = np.append(zbar, 1.0)
    return u / np.linalg.norm(u)


def fear_sweep(out_dir: str, shifts=(0.0, 1.0, 2.0), seeds=(901, 902, 903), cells=(("crossing", 30),),
               danger_gate_m: float | None = None, radius: float | None = None) -> dict:
    """``danger_gate_m``: fly with ``agents.policy.FastHead.gate_m`` (None: the shipped rule);
    ``radius``: fly the shipped part and the trust region's two ends instead of ``shifts``."""
    import torch

    from agents.agent import DEFAULT_CHECKPOINT

    from .probe import Prober

    torch.set_num_threads(1)
    prober = Prober(cache_dir=Path(out_dir) / "policy-runs")
    d = prober.shipped.size
    zbar = np.zeros(d - 1)
    if radius is None:
        moves = [(f"bias shift {s:g}", {"bias_shift": s}, np.eye(d)[-1] * s) for s in shifts]
    else:
        z, _ = prober._heldout()           # flown once (a minute), then kept under out_dir
        zbar = z.astype(np.float64).mean(axis=0)
        u = fear_direction(zbar)
        moves = [(f"{label} of radius {radius:g}", {"trust_radius": radius, "end": label}, sign * radius * u)
                 for label, sign in (("shipped", 0.0), ("most fearful", 1.0), ("most fearless", -1.0))]
    rows = []
    for k, (label, key, delta) in enumerate(moves):
        theta = (prober.shipped.astype(np.float64) + delta).astype(np.float32)
        probe = prober.probe(theta)
        shift = float(zbar @ delta[:-1] + delta[-1])
        runs = []
        for (scenario, n), seed in itertools.product(cells, seeds):
            t0 = time.monotonic()
            w = fly_world(scenario, n, seed, lambda c: replace(c, run="bench-fear", stack="hfgat", shield=False,
                                                        danger_gate_m=danger_gate_m),
                          prepare=_moved(delta))
            runs.append({"scenario": scenario, "uavs": n, "seed": seed, **mission_score(w.uav_results()),
                         "wall_s": round(time.monotonic() - t0, 1)})
            print(f"bench fear-sweep [{k + 1}/{len(moves)}] {label}, {scenario} {n} seed {seed}: "
                  f"success {runs[-1]['success_rate']:.3f}, collisions {runs[-1]['collision_rate']:.3f}",
                  file=sys.stderr, flush=True)
        rows.append({**key, "mean_logit_shift": round(shift, 4), "distance": round(float(np.linalg.norm(delta)), 4),
                     "probe": probe, **sweep_means(runs)})
    base = next((r for r in rows if r["distance"] == 0.0), None)
    doc = {"benchmark": "fear-sweep", "clock": "in-process world core, lockstep, shield off, no federated learning",
           "checkpoint_sha256": hashlib.sha256(Path(DEFAULT_CHECKPOINT).read_bytes()).hexdigest(),
           "what": ("the shipped model with its federated part's bias raised by bias_shift: every pair's danger "
                    "logit up by that much") if radius is None else (
                    "the shipped model's federated part moved by trust_radius along the direction that raises "
                    "(most fearful) or lowers (most fearless) the held-out pairs' mean danger logit most"),
           "mean_logit_shift": "over the probe's held-out pairs (hfgat bench probe)",
           "danger_gate_m": danger_gate_m, "trust_radius": radius,
           "cells": [{"scenario": s, "uavs": n} for s, n in cells], "seeds": list(seeds), "rows": rows,
           "targets": {} if base is None else {
               f"success_within_{SUCCESS_KEPT_WITHIN:g}_of_the_unmoved_at_every_move":
                   all(r["success_rate"] >= base["success_rate"] - SUCCESS_KEPT_WITHIN for r in rows),
               "no_collision_at_any_shift": all(r["collision_rate"] == 0.0 for r in rows)}}
    name = "fear-sweep" if danger_gate_m is None else f"fear-sweep-gate-{danger_gate_m:g}m"
    if radius is not None:
        name += f"-trust-{radius:g}"
    return write_results(doc, Path(out_dir), name, _figure)


def _figure(doc: dict, path: Path) -> None:
    from ..figures import pyplot

    plt = pyplot()
    rows = sorted(doc["rows"], key=lambda r: r.get("mean_logit_shift", r.get("bias_shift")))
    x = [r.get("mean_logit_shift", r.get("bias_shift")) for r in rows]
    fig, ax = plt.subplots(1, 3, figsize=(12, 3.6))
    ax[0].semilogy(x, [max(r["probe"]["abeam"]["danger_straight"], 1e-5) for r in rows], "o-", label="abeam, straight")
    ax[0].semilogy(x, [max(r["probe"]["head-on"]["danger_least"], 1e-5) for r in rows], "s-", label="head-on, least")
    ax[0].set(xlabel="mean danger logit shift", title="what the probe reads")
    ax[0].legend(fontsize=8)
    for a, key, title in zip(ax[1:], ("success_rate", "mean_time_to_goal_s"), ("success rate", "mean time to goal (s)")):
        for c in doc["cells"]:
            a.plot(x, [np.mean([m[key] for m in r["cells"] if m["scenario"] == c["scenario"] and m["uavs"] == c["uavs"]
                                and m[key] is not None] or [np.nan]) for r in rows], "o-",
                   label=f"{c['scenario']} {c['uavs']}")
        a.set(xlabel="mean danger logit shift", title=title)
        a.legend(fontsize=8)
    gate = "" if doc.get("danger_gate_m") is None else f", danger counted below {doc['danger_gate_m']:g} m"
    what = ("the shipped model made uniformly more fearful" if doc.get("trust_radius") is None
            else f"the ends of a trust region of radius {doc['trust_radius']:g}")
    fig.suptitle(f"{what}, shield off{gate}; seeds {doc['seeds']}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
