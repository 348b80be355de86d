"""The safety shield (``--shield on``): a hard geometric last-resort check on the velocity
command the learned layers chose, from what the UAV itself knows (its own state, its
tracked neighbours, the buildings).

It predicts the next ``horizon`` seconds of the UAV under the command through the
autopilot's first-order lag, and of each neighbour at its last known velocity. Only a
command that would bring the UAV within ``min_dist`` of a neighbour, or within
``obstacle_margin`` of a building or the ground, is overridden: by the candidate closest
to it that keeps every distance (minimal intervention), or, when none does, by the one
that keeps the most. Every other command passes untouched, so with the shield on the
model still flies; the results count the interventions. Pure and vectorized, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .controller import ControllerParams, candidates


@dataclass(frozen=True)
class ShieldParams:
    horizon: float = 1.0
    """how far ahead a command is checked, s"""
    min_dist: float = 2.0
    """the closest two UAVs may come (their bodies touch at 1.0 m), m"""
    obstacle_margin: float = 1.0
    """the closest the UAV may come to a building or the ground, m"""
    tau: float = 0.2
    """the autopilot's velocity time constant (the world's dynamics), s"""
    steps: int = 10
    """predicted instants within the horizon"""


def _times(p: ShieldParams) -> np.ndarray:
    return np.linspace(p.horizon / p.steps, p.horizon, p.steps)


def lag_paths(pos: np.ndarray, vel: np.ndarray, cmds: np.ndarray, t: np.ndarray, tau: float) -> np.ndarray:
    """Positions (m, s, 3) at times ``t`` (s,) from ``pos``/``vel`` (3,) under each command
    of ``cmds`` (m, 3), the velocity relaxing to it with time constant ``tau``."""
    lag = t - tau * (1.0 - np.exp(-t / tau))            # integral of (1 - exp(-t / tau))
    return pos + vel * t[None, :, None] + (cmds - vel)[:, None, :] * lag[None, :, None]


def obstacle_clearance(paths: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Per path (m,), the smallest distance to a building (0 inside) or the ground."""
    clear = paths[..., 2].min(axis=1)
    if len(boxes):
        b = np.asarray(boxes, dtype=float).reshape(-1, 6)
        gap = np.maximum(np.maximum(b[:, :3] - paths[:, :, None, :], paths[:, :, None, :] - b[:, 3:]), 0.0)
        clear = np.minimum(clear, np.linalg.norm(gap, axis=-1).min(axis=(1, 2)))
    return clear


def clearance(pos: np.ndarray, vel: np.ndarray, cmds: np.ndarray, nbr_pos: np.ndarray, nbr_vel: np.ndarray,
              boxes: np.ndarray, p: ShieldParams) -> np.ndarray:
    """Per command (m,), the smallest margin it keeps within the horizon: min over
    neighbours of (distance - min_dist) and over buildings and the ground of (distance -
    obstacle_margin). Negative: the command breaks a distance."""
    t = _times(p)
    paths = lag_paths(pos, vel, cmds, t, p.tau)                          # (m, s, 3)
    margin = obstacle_clearance(paths, boxes) - p.obstacle_margin
    if len(nbr_pos):
        nbr = nbr_pos[:, None, :] + nbr_vel[:, None, :] * t[None, :, None]    # (k, s, 3)
        d = np.linalg.norm(paths[:, None, :, :] - nbr[None], axis=-1)        # (m, k, s)
        margin = np.minimum(margin, d.min(axis=(1, 2)) - p.min_dist)
    return margin


def shield(vcmd: np.ndarray, pos: np.ndarray, vel: np.ndarray, nbr_pos: np.ndarray, nbr_vel: np.ndarray,
           boxes: np.ndarray, ctrl: ControllerParams, p: ShieldParams = ShieldParams()) -> tuple[np.ndarray, bool]:
    """(the command to fly, whether the shield overrode ``vcmd``)."""
    own = clearance(pos, vel, vcmd[None], nbr_pos, nbr_vel, boxes, p)[0]
    if own >= 0.0:
        return vcmd, False
    cand = candidates(vcmd, vel, ctrl)[1:]
    keep = clearance(pos, vel, cand, nbr_pos, nbr_vel, boxes, p)
    ok = keep >= 0.0
    if ok.any():
        dev = np.linalg.norm(cand - vcmd, axis=1)
        best = int(np.argmin(np.where(ok, dev, np.inf)))
    else:
        best = int(np.argmax(keep))
        if keep[best] <= own:
            return vcmd, False          # nothing keeps more room than the command itself
    return cand[best], True
