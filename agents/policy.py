"""The policy head of layers 1 and 2 (issue 21; docs/design-policy.md): the networks score
the controller's candidate velocities, and the UAV flies the best.

    cost(c) = pref(c, h_i, context) + softplus(beta) * max_j danger(e_j, g_jc)

- ``pair_geometry``: candidate c against neighbour j (closest approach of the relative
  motion if the UAV flies c, the distance now, the closing speed), for all pairs at once;
- ``danger``: the probability that j comes within the safety radius within the horizon
  if the UAV flies c, from j's temporal embedding (the T-GAT block's GRU) and g_jc. Its
  last linear layer is the federated part (trained on the UAV's own self-labels);
- ``pref``: how much the UAV wants c (goal, buildings, ground), from the candidate in the
  UAV's heading frame, its own embedding h_i and the attention context.

``PolicyHead`` is the torch module (training); ``FastHead`` the same forward in numpy
for the decision (one matrix product per layer for every pair, no module overhead).
Shapes: M candidates, N neighbours, H the T-GAT embedding size.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from .controller import ControllerParams, ray_box_time
from .features import closest_approach

N_GEOM = 6
N_CAND = 10
DEVIATION = 6
"""the column of ``candidate_features`` that holds the size of the deviation from the
preferred velocity (what the reflexive manoeuvre keeps of the goal)"""
PROJ = 8
HIDDEN = 32
HORIZON_S = 6.0
"""how far ahead the pair geometry looks, s"""


def pair_geometry(pos: np.ndarray, cand: np.ndarray, npos: np.ndarray, nvel: np.ndarray) -> np.ndarray:
    """(M, N, N_GEOM) float32: per candidate and neighbour, the distance and time of
    closest approach of the neighbour's motion relative to the UAV flying the candidate,
    the distance now, the closing speed, and two near-field terms."""
    rel_p = (npos - pos)[None]                                   # (1, N, 3)
    rel_v = nvel[None] - cand[:, None]                           # (M, N, 3)
    tc, dc = closest_approach(rel_p, rel_v, HORIZON_S)
    dist = np.linalg.norm(rel_p, axis=-1)                        # (1, N)
    closing = -np.sum(rel_p * rel_v, axis=-1) / np.maximum(dist, 1e-6)
    dist = np.broadcast_to(dist, dc.shape)
    return np.stack([dc / 10.0, tc / HORIZON_S, dist / 50.0, closing / 20.0, np.exp(-dc / 2.0), np.exp(-dist / 5.0)],
                    axis=-1).astype(np.float32)


def candidate_features(pos: np.ndarray, cand: np.ndarray, v_pref: np.ndarray, vel: np.ndarray, boxes: np.ndarray,
                       ctrl: ControllerParams) -> np.ndarray:
    """(M, N_CAND) float32: the candidate and its deviation from the preferred velocity in
    the UAV's heading frame, the deviation's size, the speed, and the times (over the
    horizon) to the nearest building and to the ground under it."""
    h = v_pref if v_pref[0] ** 2 + v_pref[1] ** 2 > 1e-12 else vel
    yaw = np.arctan2(h[1], h[0])
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    vm = ctrl.v_max
    cf = cand @ rot.T / vm
    dv = (cand - v_pref) @ rot.T / vm
    t_obs = np.full(len(cand), np.inf)
    if len(boxes):
        b = np.asarray(boxes).reshape(-1, 6)
        reach = vm * HORIZON_S + ctrl.obstacle_margin
        near = np.all((pos >= b[:, :3] - reach) & (pos <= b[:, 3:] + reach), axis=1)
        if near.any():
            t_obs = ray_box_time(pos, cand, b[near, :3], b[near, 3:], ctrl.obstacle_margin).min(axis=1)
    above = pos[2] - ctrl.ground_margin
    with np.errstate(divide="ignore"):
        t_ground = np.where(cand[:, 2] < 0, np.maximum(above, 0.0) / -cand[:, 2], np.inf)
    return np.column_stack([cf, dv, np.linalg.norm(dv, axis=1), np.linalg.norm(cand, axis=1) / vm,
                            np.minimum(t_obs, HORIZON_S) / HORIZON_S,
                            np.minimum(t_ground, HORIZON_S) / HORIZON_S]).astype(np.float32)


class PolicyHead(nn.Module):
    def __init__(self, embed: int = 32) -> None:
        super().__init__()
        self.e_proj = nn.Linear(embed, PROJ)
        self.danger = nn.Sequential(nn.Linear(PROJ + N_GEOM, HIDDEN), nn.ReLU(), nn.Linear(HIDDEN, 1))
        self.own_proj = nn.Linear(embed, PROJ)
        self.ctx_proj = nn.Linear(embed, PROJ)
        self.pref = nn.Sequential(nn.Linear(N_CAND + 2 * PROJ, HIDDEN), nn.ReLU(), nn.Linear(HIDDEN, 1))
        self.beta = nn.Parameter(torch.tensor(2.0))

    def danger_inputs(self, h_j: torch.Tensor, geom: torch.Tensor) -> torch.Tensor:
        """(B, M, N, PROJ + N_GEOM): what the danger network reads per pair."""
        e = self.e_proj(h_j)[:, None].expand(-1, geom.shape[1], -1, -1)
        return torch.cat([e, geom], dim=-1)

    def forward(self, h_j, h_i, context, geom, cand, mask, reflexive: bool = False):
        """h_j (B, N, H), h_i (B, H), context (B, H), geom (B, M, N, G), cand (B, M, C),
        mask (B, N) -> cost (B, M), danger logits (B, M, N)."""
        logit = self.danger(self.danger_inputs(h_j, geom)).squeeze(-1)
        danger = torch.sigmoid(logit).masked_fill(~mask[:, None, :], 0.0)
        dmax = danger.max(dim=-1).values if danger.shape[-1] else torch.zeros(danger.shape[:2])
        M = cand.shape[1]
        x = torch.cat([cand, self.own_proj(h_i)[:, None].expand(-1, M, -1),
                       self.ctx_proj(context)[:, None].expand(-1, M, -1)], dim=-1)
        pref = self.pref(x).squeeze(-1)
        if reflexive:
            pref = 0.05 * cand[..., DEVIATION]      # the goal nearly ignored: the deviation's size only
        return pref + nn.functional.softplus(self.beta) * dmax, logit


def _relu(x):
    return np.maximum(x, 0.0)


class FastHead:
    """``PolicyHead``'s forward in numpy, for one decision (B = 1)."""

    def __init__(self, head: PolicyHead) -> None:
        def w(m):
            # views of the torch weights, not copies: a federated update (in place) shows here
            return m.weight.detach().numpy().T, m.bias.detach().numpy()

        self.e = w(head.e_proj)
        self.d1, self.d2 = w(head.danger[0]), w(head.danger[2])
        self.o, self.c = w(head.own_proj), w(head.ctx_proj)
        self.p1, self.p2 = w(head.pref[0]), w(head.pref[2])
        self.beta = float(nn.functional.softplus(head.beta.detach()))

    def danger_hidden(self, h_j: np.ndarray, geom: np.ndarray) -> np.ndarray:
        """(M, N, HIDDEN): the danger network's last hidden layer (the federated part's input)."""
        e = h_j @ self.e[0] + self.e[1]                                          # (N, PROJ)
        x = np.concatenate([np.broadcast_to(e, geom.shape[:2] + (PROJ,)), geom], axis=-1)
        return _relu(x @ self.d1[0] + self.d1[1])

    def cost(self, h_j, h_i, context, geom, cand, reflexive: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """cost (M,), danger probabilities (M, N)."""
        if len(h_j):
            logit = (self.danger_hidden(h_j, geom) @ self.d2[0] + self.d2[1])[..., 0]
            danger = 1.0 / (1.0 + np.exp(-np.clip(logit, -60, 60)))
            dmax = danger.max(axis=1)
        else:
            danger, dmax = np.zeros((len(cand), 0), np.float32), np.zeros(len(cand), np.float32)
        if reflexive:
            pref = 0.05 * cand[:, DEVIATION]
        else:
            own = h_i @ self.o[0] + self.o[1]
            ctx = context @ self.c[0] + self.c[1]
            x = np.concatenate([cand, np.broadcast_to(own, (len(cand), PROJ)), np.broadcast_to(ctx, (len(cand), PROJ))],
                               axis=1)
            pref = (_relu(x @ self.p1[0] + self.p1[1]) @ self.p2[0] + self.p2[1])[:, 0]
        return pref + self.beta * dmax, danger
