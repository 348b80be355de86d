"""The privileged expert (issue 21): a centralised planner with the world's true state and
a lookahead, for training the learned decision path by imitation and as the paper's
"centralized" baseline. In process only: it reads ``sim_world.world.World`` directly.

Each tick the UAVs plan in priority order (nearest to its goal first). Each scores the
controller's candidate velocities by flying them ``horizon`` seconds ahead through the
autopilot's first-order lag, against the true futures of the UAVs already planned this
tick (their chosen commands, through the same lag) and the constant-velocity futures of
the rest, and against the buildings and the ground:

    cost(c) = |c - v_pref| / v_max + w_sep * sum_j relu(1 - d_j(c) / sep)^2
              + w_obs * relu(1 - clearance(c) / margin)^2

where d_j(c) is the closest the two come within the horizon. The cost of every
candidate is kept: the learner imitates the whole ranking, not only the winner.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.controller import ControllerParams, candidates, goal_velocity
from agents.shield import lag_paths, obstacle_clearance


@dataclass(frozen=True)
class ExpertParams:
    horizon: float = 4.0
    """lookahead, s"""
    steps: int = 16
    """predicted instants within it"""
    sep: float = 3.0
    """separation the expert keeps with margin, m (bodies touch at 1.0 m)"""
    w_sep: float = 2.0
    margin: float = 3.0
    """clearance from buildings and the ground, m"""
    w_obs: float = 8.0
    reach: float = 80.0
    """UAVs farther than this are ignored, m"""
    tau: float = 0.2
    """the autopilot's velocity time constant, s"""


def plan(pos: np.ndarray, vel: np.ndarray, goals: np.ndarray, active: np.ndarray, boxes: np.ndarray,
         ctrl: ControllerParams, p: ExpertParams = ExpertParams()) -> tuple[np.ndarray, list]:
    """One tick of the centralised plan: (commands (n, 3), per planned UAV (i, candidates
    (m, 3), costs (m,))). ``active``: the UAVs to plan (others hover in place)."""
    n = len(pos)
    t = np.linspace(p.horizon / p.steps, p.horizon, p.steps)
    cmds = np.zeros((n, 3))
    # the futures the others are assumed to fly: constant velocity until planned
    futures = pos[:, None, :] + vel[:, None, :] * t[None, :, None]          # (n, s, 3)
    order = np.argsort(np.linalg.norm(goals - pos, axis=1), kind="stable")
    ranked = []
    for i in order.tolist():
        if not active[i]:
            continue
        v_pref = goal_velocity(pos[i], goals[i], boxes, ctrl)
        cand = candidates(v_pref, vel[i], ctrl)
        paths = lag_paths(pos[i], vel[i], cand, t, p.tau)                    # (m, s, 3)
        cost = np.linalg.norm(cand - v_pref, axis=1) / ctrl.v_max
        near = np.nonzero((np.linalg.norm(pos - pos[i], axis=1) < p.reach) & (np.arange(n) != i))[0]
        if len(near):
            d = np.linalg.norm(paths[:, None, :, :] - futures[near][None], axis=-1).min(axis=2)   # (m, k)
            cost = cost + p.w_sep * (np.maximum(0.0, 1.0 - d / p.sep) ** 2).sum(axis=1)
        clear = obstacle_clearance(paths, boxes)
        cost = cost + p.w_obs * np.maximum(0.0, 1.0 - clear / p.margin) ** 2
        best = int(np.argmin(cost))
        cmds[i] = cand[best]
        futures[i] = paths[best]
        ranked.append((i, cand, cost))
    return cmds, ranked
