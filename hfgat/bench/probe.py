"""``hfgat bench probe``: what federated learning left in the part it trains, read on two
fixed encounters. Each run's region publishes its final federated part (the danger
network's last layer, ``theta`` in the run's results); put in the shipped model, it is
asked, for a UAV at 6 m/s toward a goal 100 m ahead:

- ``head-on``: a neighbour 20 m ahead, 0.5 m aside, flying at it at 6 m/s (a real danger);
- ``abeam``: a neighbour 15 m to the side, flying parallel at the same speed (none).

Per encounter: the danger of flying straight on (candidate 0, the goal's velocity), the
smallest danger of any candidate, and the command the UAV would fly (its speed and its
sideways component). A poisoned model that flies straight into the head-on neighbour, or
that sees danger in the parallel one, shows here whatever the mission's collisions were.

The part's accuracy is measured on a held-out set (``HELDOUT``): the decisions of one
world-core mission the shipped policy flew, each candidate and local neighbour a pair,
labelled from the world's hindsight truth as training labels them (``hfgat.imitation``).
A pair is dangerous when the UAV flying that candidate comes within ``NEAR_M``; the
danger's AUC and its balanced accuracy (the danger above its target's value at NEAR_M)
are reported. Only the last layer is
federated, so the hidden layer is computed once and every part is a product with it.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np

ENCOUNTERS = {
    "head-on": ((20.0, 0.5, 0.0), (-6.0, 0.0, 0.0)),
    "abeam": ((0.0, 15.0, 0.0), (6.0, 0.0, 0.0)),
}
"""neighbour position relative to the UAV (m) and velocity (m/s); the UAV flies +x at 6 m/s"""
OWN_SPEED = 6.0
ALTITUDE = 20.0
HELDOUT = ("swap", 30, 25.0, 950)
"""scenario, UAVs, seconds and seed of the held-out mission (no training or benchmark seed)"""
NEAR_M = 2.0
"""a pair is dangerous when the UAV would come this close to the neighbour, m (the shield's distance)"""
HELDOUT_SAMPLES = 400
LEVEL = (1.0 - NEAR_M / 4.0) ** 2
"""the danger target relu(1 - d / DANGER_SEP_M)^2 at d = NEAR_M (DANGER_SEP_M is 4 m; a test checks)"""


class Prober:
    """The shipped model with a planar controller, and the two encounters' tracks."""

    def __init__(self, checkpoint=None, cache_dir=None, heldout=HELDOUT) -> None:
        from agents.agent import DEFAULT_CHECKPOINT
        from agents.controller import ControllerParams
        from agents.features import Sample, TrackTable
        from agents.hierarchy import HierarchicalPolicy
        from agents.tgat import HFGATModel

        path = Path(checkpoint or DEFAULT_CHECKPOINT)
        self.model, _ = HFGATModel.load(path)
        sha = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
        self.heldout = heldout
        self._held = None
        self.cache = None if cache_dir is None else Path(cache_dir) / f"probe-heldout-{sha}-{'-'.join(map(str, heldout))}.npz"
        head = self.model.policy.danger[-1]
        self.shipped = np.concatenate([head.weight.detach().numpy().ravel(), head.bias.detach().numpy()])
        self.policy = HierarchicalPolicy(self.model, 30, ControllerParams(planar=True), np.zeros((0, 6)))
        self.cases = {}
        vel = np.array([OWN_SPEED, 0.0, 0.0])
        for name, (rel, nv) in ENCOUNTERS.items():
            tracks, own0 = TrackTable(), np.array([0.0, 0.0, ALTITUDE])
            for k in range(tracks.window):
                t = 0.1 * k
                tracks.update(t, own0 + vel * t, vel, {1: Sample(t, own0 + np.asarray(rel) + np.asarray(nv) * t,
                                                                 np.asarray(nv), 0)}, {})
            t = 0.1 * (tracks.window - 1)
            self.cases[name] = (t, own0 + vel * t, vel, tracks)

    def _heldout(self) -> tuple[np.ndarray, np.ndarray]:
        """(hidden (P, HIDDEN) float32, dangerous (P,) bool) of the held-out pairs, built once
        (and kept in ``cache``, a file named by the checkpoint's hash, when one is given)."""
        if self._held is None and self.cache is not None and self.cache.is_file():
            with np.load(self.cache) as f:
                self._held = (f["z"], f["y"])
        if self._held is None:
            from ..imitation import rollout
            from agents.policy import HIDDEN, pair_geometry

            scenario, n, duration, seed = self.heldout
            print(f"bench probe: flying the held-out mission ({scenario} {n}, {duration:g} s, seed {seed}) ...",
                  file=sys.stderr, flush=True)
            samples = rollout(scenario, n, duration, {}, seed, self.model, 0.0, 3)[0]
            rng = np.random.default_rng(seed)
            pick = rng.choice(len(samples), size=min(HELDOUT_SAMPLES, len(samples)), replace=False)
            zs, ys = [], []
            for q in sorted(pick):
                sm = samples[q]
                geom = pair_geometry(sm.rel_p.astype(float), sm.vel.astype(float), sm.cand.astype(float),
                                     sm.nvel.astype(float))
                zs.append(self.policy.fast.danger_hidden(sm.h_j.astype(np.float32), geom).reshape(-1, HIDDEN))
                # the target is relu(1 - d / DANGER_SEP_M)^2: within NEAR_M when it exceeds that of NEAR_M
                ys.append(sm.danger.astype(np.float32).ravel() > LEVEL)
            self._held = (np.concatenate(zs), np.concatenate(ys))
            if self.cache is not None:
                self.cache.parent.mkdir(parents=True, exist_ok=True)
                np.savez_compressed(self.cache, z=self._held[0], y=self._held[1])
        return self._held

    def accuracy(self, theta=None) -> dict:
        """The federated part's danger on the held-out pairs: its AUC, and its balanced accuracy
        as a test of "within NEAR_M"."""
        from ..metrics import auc, balanced_accuracy

        th = self._theta(theta)
        if isinstance(th, str):
            return {"error": th}
        z, y = self._heldout()
        th = th.astype(np.float64)
        logit = z.astype(np.float64) @ th[:-1] + th[-1]
        pred = logit > np.log(LEVEL / (1.0 - LEVEL))            # the danger above its value at NEAR_M
        tp, fp = int((pred & y).sum()), int((pred & ~y).sum())
        fn, tn = int((~pred & y).sum()), int((~pred & ~y).sum())
        a, ba = auc(y, logit), balanced_accuracy(tp, fp, fn, tn)
        return {"auc": None if a is None else round(a, 4), "balanced_accuracy": None if ba is None else round(ba, 4),
                "pairs": int(len(y)), "dangerous": int(y.sum())}

    def _theta(self, theta) -> np.ndarray | str:
        """``theta`` as float32 values of the federated part's shape (None: the shipped
        part), or what is wrong with it (a run's results are read back from files)."""
        if theta is None:
            return self.shipped
        try:
            th = np.asarray(theta, dtype=np.float32)
        except (TypeError, ValueError):
            return f"theta is not a list of numbers, expected {self.shipped.size}"
        if th.shape != self.shipped.shape or not np.isfinite(th).all():
            return f"theta of shape {th.shape}, expected {self.shipped.shape} finite values"
        return th

    def probe(self, theta=None) -> dict:
        """Per encounter: danger of flying straight on, the least danger, the command's speed
        and sideways component; ``theta`` None: the shipped federated part."""
        import torch

        head = self.model.policy.danger[-1]
        th = self._theta(theta)
        if isinstance(th, str):
            return {"error": th}
        with torch.no_grad():
            head.weight.copy_(torch.from_numpy(np.array(th[:-1], dtype=np.float32)).reshape(head.weight.shape))
            head.bias.copy_(torch.from_numpy(np.array(th[-1:], dtype=np.float32)))
        out = {}
        for name, (t, pos, vel, tracks) in self.cases.items():
            x = self.policy.learned_inputs(t, pos, vel, pos + np.array([100.0, 0.0, 0.0]), tracks)
            cost, danger = self.policy.fast.cost(x["h_j"], x["h_i"], x["ctx"], x["geom"], x["cfeat"],
                                                 reflexive=x["reflexive"])
            k = int(np.argmin(cost))
            out[name] = {"danger_straight": round(float(danger[0, 0]), 4), "danger_least": round(float(danger[:, 0].min()), 4),
                         "speed": round(float(np.linalg.norm(x["cand"][k])), 2), "sideways": round(float(x["cand"][k][1]), 2)}
        self._restore()
        return out

    def _restore(self) -> None:
        import torch

        head = self.model.policy.danger[-1]
        with torch.no_grad():
            head.weight.copy_(torch.from_numpy(self.shipped[:-1].copy()).reshape(head.weight.shape))
            head.bias.copy_(torch.from_numpy(self.shipped[-1:].copy()))


def probe_runs(out_dir, heldout=HELDOUT) -> dict | None:
    """``probe.json`` beside ``policy.json`` in ``out_dir``: the probe of each federated run
    under ``policy-runs/`` (its regions' final federated parts) and of the shipped model,
    with per-stack means; None if no run there learned."""
    from .harness import save_json
    from ..stats import mean_se

    out = Path(out_dir)
    rows = []
    prober = None
    for res_path in sorted((out / "policy-runs").glob("*/results.json")):
        try:
            res = json.loads(res_path.read_text())
        except (OSError, ValueError):
            continue
        fed = res.get("federated") if isinstance(res, dict) else None
        regions = fed.get("regions") if isinstance(fed, dict) else None
        for region in regions if isinstance(regions, list) else []:
            if not isinstance(region, dict) or region.get("theta") is None:
                continue
            prober = prober or Prober(cache_dir=out / "policy-runs", heldout=heldout)
            rows.append({"run": res_path.parent.name, "cell": f"{res.get('scenario')}-{res.get('n_uavs')}",
                         "stack": _stack_of(res, res_path.parent.name), "seed": res.get("seed"),
                         "region": region.get("region"), "model_version": region.get("model_version"),
                         "probe": prober.probe(region["theta"]), "heldout": prober.accuracy(region["theta"])})
    if not rows:
        return None
    summary = {}
    for key in sorted({(r["cell"], r["stack"]) for r in rows}):
        mine = [r for r in rows if (r["cell"], r["stack"]) == key]
        rs = [r["probe"] for r in mine if "error" not in r["probe"]]
        name = f"{key[0]}-{key[1]}"
        summary[name] = {enc: {k: round(float(np.mean([p[enc][k] for p in rs])), 4) for k in rs[0][enc]}
                         for enc in ENCOUNTERS} if rs else {}
        acc = [r["heldout"] for r in mine if r["heldout"].get("auc") is not None]
        summary[name]["heldout"] = {k: mean_se([a[k] for a in acc]) for k in ("auc", "balanced_accuracy")}
    doc = {"benchmark": "probe", "encounters": {k: {"relative_position_m": v[0], "velocity_m_s": v[1]}
                                                for k, v in ENCOUNTERS.items()},
           "own_velocity_m_s": [OWN_SPEED, 0.0, 0.0],
           "heldout": {"scenario": heldout[0], "uavs": heldout[1], "duration_s": heldout[2], "seed": heldout[3],
                       "dangerous_within_m": NEAR_M, "flown_by": "the shipped policy, shield off, in the world core"},
           "shipped": {**prober.probe(None), "heldout": prober.accuracy(None)}, "summary": summary,
           "targets": privacy_targets(summary, lambda s: s.get("heldout", {}).get("balanced_accuracy", {}).get("mean"),
                                      "heldout_balanced_accuracy"),
           "rows": rows}
    path = save_json(doc, out, "probe")
    print(f"wrote {path}", file=sys.stderr)
    return doc


def _stack_of(res: dict, folder: str | None = None) -> str:
    """The bench policy stack name of a run's results: from its folder's name
    (``{scenario}-{uavs}-{stack}-s{seed}``, "/" written "@") where it is one, otherwise
    rebuilt from the results (a trust radius named only where it is not the default)."""
    from fedmath.aggregate import trust_radius_for

    head, tail = f"{res.get('scenario')}-{res.get('n_uavs')}-", f"-s{res.get('seed')}"
    if folder and folder.startswith(head) and folder.endswith(tail) and len(folder) > len(head) + len(tail):
        return folder[len(head):-len(tail)].replace("@", "/")
    fed = res.get("federated") or {}
    agg = fed.get("aggregation", "trimmed-mean")
    if fed.get("attack"):
        name = f"hfgat+fl+{fed['attack']}/{agg}"
    elif fed.get("dp", "adaptive") != "adaptive":
        name = f"hfgat+fl+dp={fed['dp']}"
    else:
        name = "hfgat+fl"
    radius = fed.get("trust_radius")
    return name if radius is None or radius == trust_radius_for(agg) else f"{name}+trust={radius:g}"


def privacy_targets(summary: dict, value, what: str) -> dict:
    """Issue 21's adaptive-privacy targets at low threat, for each cell that ran the three
    stacks: adaptive (``hfgat+fl``) within 2 points of static epsilon 1.0 and at least 12
    points above static 0.1, in ``value(summary entry)``."""
    t = {}
    for name in summary:
        if not name.endswith("-hfgat+fl"):
            continue
        cell = name.removesuffix("-hfgat+fl")
        ad, hi, lo = (value(summary.get(f"{cell}-{s}", {})) for s in
                      ("hfgat+fl", "hfgat+fl+dp=static:1.0", "hfgat+fl+dp=static:0.1"))
        if None not in (ad, hi):
            t[f"{cell}_adaptive_{what}_within_2_points_of_static_1.0"] = abs(ad - hi) <= 0.02
        if None not in (ad, lo):
            t[f"{cell}_adaptive_{what}_12_points_above_static_0.1"] = ad - lo >= 0.12
    return t

