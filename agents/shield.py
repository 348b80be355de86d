"""The safety shield (``--shield on``): a hard geometric last-resort check on the velocity
command the learned layers chose, from what the UAV itself knows (its own state, its
tracked neighbours, the buildings).

It predicts the next ``horizon`` seconds of the UAV under the command through the
autopilot's first-order lag with the airframe's acceleration limits (without them, a
reversal at cruise speed looks done in a few tenths of a second when it takes two), and
of each neighbour at its last known velocity; then both braking to a stop as hard as
the airframe allows, so that the end of the horizon leaves room to stop. Only a command
that would bring the UAV within ``min_dist`` of a neighbour, or within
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
class Airframe:
    """What the world's airframe can do (``sim_world.dynamics.MultirotorParams``; a test
    checks that they agree): the shield and the policy's geometry predict with it."""
    tau: float = 0.2
    """the autopilot's velocity time constant, s"""
    a_horizontal: float = 6.87
    """the largest horizontal acceleration (a 35 degree tilt), m/s^2"""
    a_up: float = 9.81
    """the largest upward acceleration (thrust to weight 2), m/s^2"""
    a_down: float = 4.905
    """the largest downward acceleration the autopilot commands, m/s^2"""
    v_max: float = 12.0
    """the speed cap: a faster command is flown at this speed, m/s"""


AIRFRAME = Airframe()


@dataclass(frozen=True)
class ShieldParams:
    horizon: float = 1.0
    """how far ahead a command is checked, s"""
    min_dist: float = 2.0
    """the closest two UAVs may come (their bodies touch at 1.0 m), m"""
    obstacle_margin: float = 1.0
    """the closest the UAV may come to a building or the ground, m"""
    airframe: Airframe = AIRFRAME
    steps: int = 20
    """predicted instants within the horizon"""
    brake_steps: int = 12
    """predicted instants of the stop after it"""
    tie_m: float = 0.3
    """when no command keeps every distance: how much less room than the most a command
    may keep and still be taken for passing on the right, m"""


def _times(p: ShieldParams) -> np.ndarray:
    return np.linspace(p.horizon / p.steps, p.horizon, p.steps)


def lag_paths(pos: np.ndarray, vel: np.ndarray, cmds: np.ndarray, t: np.ndarray, tau: float) -> np.ndarray:
    """Positions (m, s, 3) at times ``t`` (s,) from ``pos``/``vel`` (3,) under each command
    of ``cmds`` (m, 3), the velocity relaxing to it with time constant ``tau``."""
    lag = t - tau * (1.0 - np.exp(-t / tau))            # integral of (1 - exp(-t / tau))
    return pos + vel * t[None, :, None] + (cmds - vel)[:, None, :] * lag[None, :, None]


def _gap(g0: np.ndarray, t: np.ndarray, tau: float, a) -> tuple[np.ndarray, np.ndarray]:
    """(..., s) each: a velocity gap that starts at ``g0`` (...) >= 0 and closes at
    min(gap / tau, a) (``a`` a number or (..., 1)), at the limit until it is a * tau and
    then exponentially: its value at the times ``t`` (s,) and its integral from 0 to them."""
    g0 = g0[..., None]
    t1 = np.maximum(g0 - a * tau, 0.0) / a              # how long the limit holds
    tl = np.minimum(t, t1)
    g1 = np.minimum(g0, a * tau)
    decay = np.exp(-np.maximum(t - t1, 0.0) / tau)
    return np.where(t <= t1, g0 - a * t, g1 * decay), g0 * tl - 0.5 * a * tl * tl + g1 * tau * (1.0 - decay)


def lag_offsets(gap: np.ndarray, t: np.ndarray, air: Airframe = AIRFRAME,
                velocity: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
    """(position, velocity) offsets (..., s, 3) at times ``t`` (s,) from flying on at the
    current velocity, for a command that differs from it by ``gap`` (..., 3): the
    autopilot's lag with its acceleration demand limited as the world limits it (the
    horizontal norm, and climb and descent apart), drag left out. The horizontal gap keeps
    its direction as it closes, so both have a closed form. The velocity offsets only
    when ``velocity`` is asked for (None otherwise: the policy's hot path needs none)."""
    gh = np.linalg.norm(gap[..., :2], axis=-1)
    uh = (gap[..., :2] / np.maximum(gh, 1e-12)[..., None])[..., None, :]
    h, H = _gap(gh, t, air.tau, air.a_horizontal)
    up = gap[..., 2:3] >= 0
    z, Z = _gap(np.abs(gap[..., 2]), t, air.tau, np.where(up, air.a_up, air.a_down))
    sign = np.where(up, 1.0, -1.0)
    dp = gap[..., None, :] * t[:, None]
    dp[..., :2] -= uh * H[..., None]
    dp[..., 2] -= sign * Z
    if not velocity:
        return dp, None
    dv = np.repeat(gap[..., None, :], len(t), axis=-2)
    dv[..., :2] -= uh * h[..., None]
    dv[..., 2] -= sign * z
    return dp, dv


def limited_paths(pos: np.ndarray, vel: np.ndarray, cmds: np.ndarray, t: np.ndarray,
                  air: Airframe = AIRFRAME, velocity: bool = False,
                  offsets: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """(positions, velocities), (m, s, 3) each, at times ``t`` (s,) from ``pos``/``vel``
    ((3,) or (m, 3)) under each command of ``cmds`` (m, 3), capped at the airframe's
    speed (``lag_offsets``; the velocities only when asked for). ``offsets``: the
    caller's ``lag_offsets(cmds - vel, t)`` position offsets, used for the commands that
    are not capped (the decision computes them once for the pair geometry and the obstacles)."""
    norm = np.linalg.norm(cmds, axis=1, keepdims=True)
    cap = np.minimum(1.0, air.v_max / np.maximum(norm, 1e-12))
    cmds = cmds * cap
    vel = np.broadcast_to(vel, cmds.shape)
    if offsets is not None and not velocity:
        # lag_offsets works row by row: the capped commands' rows computed anew, spliced in
        capped = np.nonzero(cap[:, 0] != 1.0)[0]
        dp, dv = offsets, None
        if len(capped):
            dp = offsets.copy()
            dp[capped] = lag_offsets(cmds[capped] - vel[capped], t, air)[0]
    else:
        dp, dv = lag_offsets(cmds - vel, t, air, velocity)
    return np.asarray(pos)[..., None, :] + vel[:, None, :] * t[None, :, None] + dp, None if dv is None else vel[:, None, :] + dv


def _brake_times(p: "ShieldParams") -> np.ndarray:
    """Instants after the horizon at which a braking UAV is checked, up to its stop."""
    a = p.airframe
    stop = a.v_max / min(a.a_horizontal, a.a_down) + 3.0 * a.tau
    return stop * (np.arange(1, p.brake_steps + 1) / p.brake_steps) ** 2     # densest while fastest


def futures(pos: np.ndarray, vel: np.ndarray, cmds: np.ndarray, nbr_pos: np.ndarray, nbr_vel: np.ndarray,
            p: "ShieldParams") -> tuple[np.ndarray, np.ndarray]:
    """(m, s + b, 3) and (k, s + b, 3): the UAV's path under each command over the
    horizon, then braking to a stop as hard as the airframe allows (the end of the horizon
    must leave it a way to stop short of what it would hit); and each neighbour's at its
    last known velocity, then braking as a UAV of this swarm would (each UAV's shield
    leaves itself the same room). One braking computation for both."""
    t = _times(p)
    paths, vels = limited_paths(pos, vel, cmds, t, p.airframe, velocity=True)
    held = nbr_pos[:, None, :] + nbr_vel[:, None, :] * t[None, :, None]
    ends = np.concatenate([paths[:, -1], held[:, -1]])
    brake, _ = limited_paths(ends, np.concatenate([vels[:, -1], nbr_vel]), np.zeros_like(ends), _brake_times(p), p.airframe)
    m = len(cmds)
    return np.concatenate([paths, brake[:m]], axis=1), np.concatenate([held, brake[m:]], axis=1)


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
    """Per command (m,), the smallest margin it keeps over the horizon and the stop after
    it: min over neighbours of (distance - min_dist) and over buildings and the ground of
    (distance - obstacle_margin). Negative: the command breaks a distance."""
    return _least(*margins(pos, vel, cmds, nbr_pos, nbr_vel, boxes, p))


def _least(obstacles: np.ndarray, per_nbr: np.ndarray) -> np.ndarray:
    """``margins``' parts folded into one margin per command."""
    return np.minimum(obstacles, per_nbr.min(axis=1)) if per_nbr.shape[1] else obstacles


def margins(pos: np.ndarray, vel: np.ndarray, cmds: np.ndarray, nbr_pos: np.ndarray, nbr_vel: np.ndarray,
            boxes: np.ndarray, p: ShieldParams) -> tuple[np.ndarray, np.ndarray]:
    """``clearance``'s parts: per command the margin to the buildings and the ground (m,),
    and to each neighbour (m, k)."""
    nbr_pos, nbr_vel = np.reshape(nbr_pos, (-1, 3)), np.reshape(nbr_vel, (-1, 3))
    paths, nbr = futures(pos, vel, cmds, nbr_pos, nbr_vel, p)
    margin = obstacle_clearance(paths, boxes) - p.obstacle_margin
    if not len(nbr_pos):
        return margin, np.zeros((len(cmds), 0))
    rel = paths[:, None] - nbr[None]                                     # (m, k, s, 3)
    rel = np.concatenate([np.broadcast_to((pos - nbr_pos)[None, :, None], rel[:, :, :1].shape), rel], axis=2)
    return margin, closest(rel).min(axis=2) - p.min_dist


def closest(rel: np.ndarray) -> np.ndarray:
    """(..., s - 1): the closest distance along each straight segment between consecutive
    relative positions (..., s, 3), so that two UAVs that pass between two instants count."""
    a, d = rel[..., :-1, :], np.diff(rel, axis=-2)
    dd = (d * d).sum(-1)
    u = np.clip(-(a * d).sum(-1) / np.maximum(dd, 1e-12), 0.0, 1.0)
    return np.linalg.norm(a + u[..., None] * d, axis=-1)


def shield(vcmd: np.ndarray, pos: np.ndarray, vel: np.ndarray, nbr_pos: np.ndarray, nbr_vel: np.ndarray,
           boxes: np.ndarray, ctrl: ControllerParams, p: ShieldParams = ShieldParams()) -> tuple[np.ndarray, bool]:
    """(the command to fly, whether the shield overrode ``vcmd``). When no candidate keeps
    every distance, of those that keep nearly the most room (``tie_m``) it takes the one
    that passes the neighbour the command came closest to on its right: both UAVs of a
    pair follow the same rule, so they turn apart rather than into the same side, as two
    shields that each chose the most room did at swap 100."""
    obst, per_nbr = margins(pos, vel, vcmd[None], nbr_pos, nbr_vel, boxes, p)
    own = float(_least(obst, per_nbr)[0])
    if own >= 0.0:
        return vcmd, False
    cand = candidates(vcmd, vel, ctrl)[1:]
    keep = clearance(pos, vel, cand, nbr_pos, nbr_vel, boxes, p)
    ok = keep >= 0.0
    if ok.any():
        dev = np.linalg.norm(cand - vcmd, axis=1)
        return cand[int(np.argmin(np.where(ok, dev, np.inf)))], True
    best = int(np.argmax(keep))
    if keep[best] <= own:
        return vcmd, False          # nothing keeps more room than the command itself
    if per_nbr.shape[1] and per_nbr[0].min() <= obst[0]:
        r = np.reshape(nbr_pos, (-1, 3))[int(np.argmin(per_nbr[0]))] - pos
        right = np.array([r[1], -r[0], 0.0]) / max(float(np.hypot(r[0], r[1])), 1e-9)
        near = keep >= keep[best] - p.tie_m
        best = int(np.argmax(np.where(near, cand @ right, -np.inf)))
    return cand[best], True
