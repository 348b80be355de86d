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
"""

from __future__ import annotations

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


class Prober:
    """The shipped model with a planar controller, and the two encounters' tracks."""

    def __init__(self, checkpoint=None) -> None:
        from agents.agent import DEFAULT_CHECKPOINT
        from agents.controller import ControllerParams
        from agents.features import Sample, TrackTable
        from agents.hierarchy import HierarchicalPolicy
        from agents.tgat import HFGATModel

        self.model, _ = HFGATModel.load(checkpoint or DEFAULT_CHECKPOINT)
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

    def probe(self, theta=None) -> dict:
        """Per encounter: danger of flying straight on, the least danger, the command's speed
        and sideways component; ``theta`` None: the shipped federated part."""
        import torch

        head = self.model.policy.danger[-1]
        th = self.shipped if theta is None else np.asarray(theta, dtype=np.float32)
        if th.shape != self.shipped.shape or not np.isfinite(th).all():
            return {"error": f"theta of shape {th.shape}, expected {self.shipped.shape} finite values"}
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


def probe_runs(out_dir) -> dict | None:
    """``probe.json`` beside ``policy.json`` in ``out_dir``: the probe of each federated run
    under ``policy-runs/`` (its regions' final federated parts) and of the shipped model,
    with per-stack means; None if no run there learned."""
    from .harness import save_json

    out = Path(out_dir)
    rows = []
    prober = None
    for res_path in sorted((out / "policy-runs").glob("*/results.json")):
        try:
            res = json.loads(res_path.read_text())
        except (OSError, ValueError):
            continue
        fed = res.get("federated") or {}
        for region in fed.get("regions") or []:
            if region.get("theta") is None:
                continue
            prober = prober or Prober()
            rows.append({"run": res_path.parent.name, "stack": _stack_of(res), "seed": res.get("seed"),
                         "region": region.get("region"), "model_version": region.get("model_version"),
                         "probe": prober.probe(region["theta"])})
    if not rows:
        return None
    summary = {}
    for stack in sorted({r["stack"] for r in rows}):
        rs = [r["probe"] for r in rows if r["stack"] == stack and "error" not in r["probe"]]
        summary[stack] = {enc: {k: round(float(np.mean([p[enc][k] for p in rs])), 4) for k in rs[0][enc]}
                          for enc in ENCOUNTERS} if rs else {}
    doc = {"benchmark": "probe", "encounters": {k: {"relative_position_m": v[0], "velocity_m_s": v[1]}
                                                for k, v in ENCOUNTERS.items()},
           "own_velocity_m_s": [OWN_SPEED, 0.0, 0.0], "shipped": prober.probe(None), "summary": summary, "rows": rows}
    path = save_json(doc, out, "probe")
    print(f"wrote {path}", file=sys.stderr)
    return doc


def _stack_of(res: dict) -> str:
    """The bench policy stack name of a run's results."""
    fed = res.get("federated") or {}
    if fed.get("attack"):
        return f"hfgat+fl+{fed['attack']}/{fed.get('aggregation')}"
    return "hfgat+fl"
