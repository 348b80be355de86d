"""The policy head of layers 1 and 2 (issue 21; docs/design-policy.md): the networks score
the controller's candidate velocities, and the UAV flies the cheapest.

    cost(c) = pref(c, h_i, context) + W_SEP * sum_j danger(e_j, g_jc)

- ``pair_geometry``: candidate c against neighbour j over the next HORIZON_S seconds,
  the UAV through the autopilot's lag and the airframe's acceleration limits under c
  (``agents.shield.lag_offsets``) and j at its last velocity (the closest
  approach and when, the distance now, the closing speed), for all pairs at once;
- ``danger``: how close j comes if the UAV flies c, as the separation penalty
  relu(1 - d / DANGER_SEP_M)^2 of the closest distance d in the next HORIZON_S seconds,
  from j's temporal embedding (the T-GAT block's GRU: how j has been moving) and g_jc.
  Trained offline on the world's hindsight truth, in flight on the UAV's own hindsight
  (the distances it later observed); its last linear layer is the federated part;
- ``pref``: how much the UAV wants c (the goal, buildings, the ground), from the
  candidate in the UAV's heading frame, its own embedding h_i and the attention context.

``PolicyHead`` is the torch module (training); ``FastHead`` the same forward in numpy
for the decision (one matrix product per layer for every pair, no module overhead).
Shapes: M candidates, N neighbours, H the T-GAT embedding size, S predicted instants.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from .controller import ControllerParams, ray_box_time
from .shield import lag_offsets, limited_paths, obstacle_clearance

N_GEOM = 7
N_CAND = 11
DEVIATION = 6
"""the column of ``candidate_features`` that holds the size of the deviation from the
preferred velocity (what the reflexive manoeuvre keeps of the goal)"""
OBSTACLE = 10
"""the column of ``candidate_features`` that holds the obstacle penalty under the limited lag"""
PROJ = 8
HIDDEN = 32
HORIZON_S = 4.0
"""how far ahead the pair geometry and the danger look, s"""
STEPS = 8
"""predicted instants within the horizon"""
DANGER_SEP_M = 4.0
"""the separation the danger penalises below (bodies touch at 1.0 m), m"""
W_SEP = 6.0
"""the danger's weight in the cost, against the deviation from the goal (in v_max units):
the smallest without a collision on tuning seeds that neither training nor the benchmark
use (``hfgat bench weight-sweep``, bench/results/weight-sweep.json)"""
OBSTACLE_MARGIN_M = 3.0
W_OBS = 8.0
TIMES = np.linspace(HORIZON_S / STEPS, HORIZON_S, STEPS)


def separation_penalty(d):
    """relu(1 - d / DANGER_SEP_M)^2: the danger's target for a closest distance d."""
    return np.maximum(0.0, 1.0 - d / DANGER_SEP_M) ** 2


def pair_geometry(rel_p: np.ndarray, vel: np.ndarray, cand: np.ndarray, nvel: np.ndarray,
                  offsets: np.ndarray | None = None) -> np.ndarray:
    """(..., M, N, N_GEOM) float32 from rel_p, nvel (..., N, 3) (neighbours relative to
    the UAV, their velocities), vel (..., 3) (the UAV's) and cand (..., M, 3): the closest
    distance and its time over the horizon (the UAV through the limited lag, the neighbour at
    constant velocity), the distance at the horizon, the distance now, the closing speed
    now, and two near-field terms. Leading dimensions broadcast (a training batch).

    The closest distance is taken along each straight segment between consecutive
    instants, from now on: at a closing speed of 20 m/s a pair moves 10 m between two
    instants, so instants alone miss an encounter that is over within one.
    The relative position r = a - b of the neighbour's drift a (N per instant) and the
    UAV's offset b (M per instant) enters through dot products, |a|^2 - 2 a.b + |b|^2 and
    the like, a few matrix products per segment rather than an (M, N, S, 3) difference.
    ``offsets``: ``lag_offsets(cand - vel, TIMES)[0]`` when the caller has them."""
    t = np.concatenate([[0.0], TIMES])
    drift = rel_p[..., None, :, :] + (nvel - vel[..., None, :])[..., None, :, :] * t[:, None, None]   # (..., S+1, N, 3)
    if offsets is None:
        offsets = lag_offsets(cand - vel[..., None, :], TIMES)[0]
    off = np.swapaxes(offsets, -2, -3)                                                          # (..., S, M, 3)
    off = np.concatenate([np.zeros_like(off[..., :1, :, :]), off], axis=-3)                     # (..., S+1, M, 3)
    aa = (drift * drift).sum(-1)[..., None, :]                                                    # (..., S+1, 1, N)
    bb = (off * off).sum(-1)[..., :, None]                                                        # (..., S+1, M, 1)
    drift_t = np.swapaxes(drift, -1, -2)
    d2 = aa + bb - 2.0 * (off @ drift_t)                                                             # (..., S+1, M, N)
    np.maximum(d2, 0.0, out=d2)
    # r_k . r_k+1 = a_k.a_k+1 - b_k+1.a_k - b_k.a_k+1 + b_k.b_k+1
    cross = ((drift[..., :-1, :, :] * drift[..., 1:, :, :]).sum(-1)[..., None, :]
             - off[..., 1:, :, :] @ drift_t[..., :-1, :, :] - off[..., :-1, :, :] @ drift_t[..., 1:, :, :]
             + (off[..., :-1, :, :] * off[..., 1:, :, :]).sum(-1)[..., :, None])
    r0e = cross - d2[..., :-1, :, :]                                                              # r_k . (r_k+1 - r_k)
    ee = np.maximum(d2[..., 1:, :, :] + d2[..., :-1, :, :] - 2.0 * cross, 1e-12)
    u = np.clip(-r0e / ee, 0.0, 1.0)
    seg = np.maximum(d2[..., :-1, :, :] + u * (2.0 * r0e + u * ee), 0.0)                          # (..., S, M, N)
    k = seg.argmin(-3)
    dmin = np.sqrt(np.take_along_axis(seg, k[..., None, :, :], -3)[..., 0, :, :])
    tk = t[k] + np.take_along_axis(u, k[..., None, :, :], -3)[..., 0, :, :] * (t[k + 1] - t[k])
    dist = np.sqrt((rel_p * rel_p).sum(-1))[..., None, :]
    rv = nvel[..., None, :, :] - cand[..., :, None, :]
    closing = -(rel_p[..., None, :, :] * rv).sum(-1) / np.maximum(dist, 1e-6)
    dist = np.broadcast_to(dist, dmin.shape)
    return np.stack([dmin / 10.0, tk / HORIZON_S, np.sqrt(d2[..., -1, :, :]) / 50.0, dist / 50.0, closing / 20.0,
                     np.exp(-dmin / 2.0), separation_penalty(dmin)], axis=-1).astype(np.float32)


def candidate_features(pos: np.ndarray, cand: np.ndarray, v_pref: np.ndarray, vel: np.ndarray, boxes: np.ndarray,
                       ctrl: ControllerParams, offsets: np.ndarray | None = None) -> np.ndarray:
    """(M, N_CAND) float32: the candidate and its deviation from the preferred velocity in
    the UAV's heading frame, the deviation's size, the speed, the times (over the
    horizon) to the nearest building and to the ground under it, and the obstacle
    penalty of the path through the limited lag (relu(1 - clearance / margin)^2).
    ``offsets``: as for ``pair_geometry``."""
    h = v_pref if v_pref[0] ** 2 + v_pref[1] ** 2 > 1e-12 else vel
    yaw = np.arctan2(h[1], h[0])
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    vm = ctrl.v_max
    cf = cand @ rot.T / vm
    dv = (cand - v_pref) @ rot.T / vm
    t_obs = np.full(len(cand), np.inf)
    paths = limited_paths(pos, vel, cand, TIMES, offsets=offsets)[0]
    near = np.zeros((0, 6))
    if len(boxes):
        b = np.asarray(boxes).reshape(-1, 6)
        reach = vm * HORIZON_S + max(ctrl.obstacle_margin, OBSTACLE_MARGIN_M)
        near = b[np.all((pos >= b[:, :3] - reach) & (pos <= b[:, 3:] + reach), axis=1)]
        if len(near):
            t_obs = ray_box_time(pos, cand, near[:, :3], near[:, 3:], ctrl.obstacle_margin).min(axis=1)
    obstacle = np.maximum(0.0, 1.0 - obstacle_clearance(paths, near) / OBSTACLE_MARGIN_M) ** 2
    above = pos[2] - ctrl.ground_margin
    with np.errstate(divide="ignore", invalid="ignore"):      # 0 / 0 on the ground: not chosen by where
        t_ground = np.where(cand[:, 2] < 0, np.maximum(above, 0.0) / -cand[:, 2], np.inf)
    return np.column_stack([cf, dv, np.linalg.norm(dv, axis=1), np.linalg.norm(cand, axis=1) / vm,
                            np.minimum(t_obs, HORIZON_S) / HORIZON_S,
                            np.minimum(t_ground, HORIZON_S) / HORIZON_S, obstacle]).astype(np.float32)


def pref_target(cfeat: np.ndarray) -> np.ndarray:
    """What the preference learns offline (..., M): the deviation from the goal velocity
    and the obstacle penalty, as the expert weighs them."""
    return cfeat[..., DEVIATION] + W_OBS * cfeat[..., OBSTACLE]


class PolicyHead(nn.Module):
    def __init__(self, embed: int = 32) -> None:
        super().__init__()
        self.e_proj = nn.Linear(embed, PROJ)
        self.danger = nn.Sequential(nn.Linear(PROJ + N_GEOM, HIDDEN), nn.ReLU(), nn.Linear(HIDDEN, 1))
        self.own_proj = nn.Linear(embed, PROJ)
        self.ctx_proj = nn.Linear(embed, PROJ)
        self.pref = nn.Sequential(nn.Linear(N_CAND + 2 * PROJ, HIDDEN), nn.ReLU(), nn.Linear(HIDDEN, 1))

    def danger_inputs(self, h_j: torch.Tensor, geom: torch.Tensor) -> torch.Tensor:
        """(B, M, N, PROJ + N_GEOM): what the danger network reads per pair."""
        e = self.e_proj(h_j)[:, None].expand(-1, geom.shape[1], -1, -1)
        return torch.cat([e, geom], dim=-1)

    def forward(self, h_j, h_i, context, geom, cand, mask, reflexive: bool = False):
        """h_j (B, N, H), h_i (B, H), context (B, H), geom (B, M, N, G), cand (B, M, C),
        mask (B, N) -> cost (B, M), danger logits (B, M, N), preference (B, M)."""
        logit = self.danger(self.danger_inputs(h_j, geom)).squeeze(-1)
        danger = torch.sigmoid(logit).masked_fill(~mask[:, None, :], 0.0).sum(dim=-1)
        M = cand.shape[1]
        x = torch.cat([cand, self.own_proj(h_i)[:, None].expand(-1, M, -1),
                       self.ctx_proj(context)[:, None].expand(-1, M, -1)], dim=-1)
        pref = self.pref(x).squeeze(-1)
        if reflexive:
            pref = 0.05 * cand[..., DEVIATION]      # the goal nearly ignored: the deviation's size only
        return pref + W_SEP * danger, logit, pref


def _relu(x):
    return np.maximum(x, 0.0)


class FastHead:
    """``PolicyHead``'s forward in numpy, for one decision (B = 1)."""

    def __init__(self, head: PolicyHead, w_sep: float = W_SEP, gate_m: float | None = None) -> None:
        self.w_sep = w_sep
        """the danger's weight in the cost (a flight parameter: ``hfgat bench weight-sweep``)"""
        self.gate_m = gate_m
        """an experiment, off (None) by default: only pairs whose predicted closest approach
        under a candidate is below this many metres add their danger to its cost. At 12 m it
        neither kept the goals of a more fearful part nor stayed collision-free on swap
        (``hfgat bench fear-sweep``, docs/design-policy.md)"""

        def w(m):
            # views of the torch weights, not copies: a federated update (in place) shows here
            return m.weight.detach().numpy().T, m.bias.detach().numpy()

        self.e = w(head.e_proj)
        self.d1, self.d2 = w(head.danger[0]), w(head.danger[2])
        self.o, self.c = w(head.own_proj), w(head.ctx_proj)
        self.p1, self.p2 = w(head.pref[0]), w(head.pref[2])

    def danger_hidden(self, h_j: np.ndarray, geom: np.ndarray) -> np.ndarray:
        """(M, N, HIDDEN): the danger network's last hidden layer (the federated part's input)."""
        e = h_j @ self.e[0] + self.e[1]                                          # (N, PROJ)
        # the first layer on [e, geom] split in two: e's part once per neighbour, not per candidate
        w = self.d1[0]
        return _relu(geom @ w[PROJ:] + (e @ w[:PROJ] + self.d1[1]))

    def cost(self, h_j, h_i, context, geom, cand, reflexive: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """cost (M,), danger probabilities (M, N)."""
        if len(h_j):
            logit = (self.danger_hidden(h_j, geom) @ self.d2[0] + self.d2[1])[..., 0]
            danger = 1.0 / (1.0 + np.exp(-np.clip(logit, -60, 60)))
        else:
            danger = np.zeros((len(cand), 0), np.float32)
        if reflexive:
            pref = 0.05 * cand[:, DEVIATION]
        else:
            own = h_i @ self.o[0] + self.o[1]
            ctx = context @ self.c[0] + self.c[1]
            x = np.concatenate([cand, np.broadcast_to(own, (len(cand), PROJ)), np.broadcast_to(ctx, (len(cand), PROJ))],
                               axis=1)
            pref = (_relu(x @ self.p1[0] + self.p1[1]) @ self.p2[0] + self.p2[1])[:, 0]
        counted = danger if self.gate_m is None else np.where(geom[..., 0] * 10.0 < self.gate_m, danger, 0.0)
        return pref + self.w_sep * counted.sum(axis=1), danger
