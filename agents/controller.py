"""Geometric 3-D avoidance: goal seeking plus sampling-based reciprocal velocity
obstacles (RVO, van den Berg et al. 2008) against neighbours, buildings and the ground.

Each candidate velocity v' is scored by ``|v' - v_pref| + w / t_c(v')`` where t_c is
the earliest time of collision with any neighbour (reciprocal: the relative velocity is
``2 v' - v - v_j``), obstacle or the ground within the horizon; the lowest score wins.
It is the reflexive manoeuvre and the fallback of the learned layers. Pure, vectorized,
no I/O. ``avoid=False`` gives goal seeking only (the comparison mode).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np


@dataclass(frozen=True)
class ControllerParams:
    cruise_speed: float = 8.0
    """preferred speed, m/s"""
    v_max: float = 12.0
    """largest commanded speed, m/s"""
    arrive_time: float = 1.5
    """slow down so as to reach the goal in about this time, s"""
    safety_radius: float = 2.5
    """UAV-UAV separation the avoidance keeps, m"""
    obstacle_margin: float = 4.0
    """clearance kept from buildings, m"""
    ground_margin: float = 8.0
    """lowest altitude the avoidance accepts, m"""
    horizon: float = 6.0
    """collisions further ahead than this are ignored, s"""
    weight: float = 6.0
    """weight w of 1 / time-to-collision"""
    planar: bool = False
    """only horizontal candidates (altitude held)"""


def segment_hits(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Entry parameter s in [0, 1] of segment a->b into each box (b, 3)/(b, 3), inf if none.
    ``a`` and ``b`` may also be (m, 1, 3) stacks of m segments: the result is then (m, b)."""
    d = b - a
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - a) / d
        t2 = (hi - a) / d
    zero = d == 0
    inside = (a >= lo) & (a <= hi)
    tmin = np.where(zero, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2)).max(axis=-1)
    tmax = np.where(zero, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2)).min(axis=-1)
    hit = (tmin <= tmax) & (tmax >= 0) & (tmin <= 1)
    return np.where(hit, np.maximum(tmin, 0.0), np.inf)


def route_target(pos: np.ndarray, goal: np.ndarray, boxes: np.ndarray, margin: float) -> np.ndarray:
    """Where to head now: the goal if the straight line to it is free of (inflated)
    buildings, else the next point of the shortest detour around the first building in
    the way: over its roof, or along its four vertical edges (a visibility graph of that
    one building, solved by Dijkstra on its few nodes). It escapes the local minima of a
    purely reactive controller; the next building is handled when it is in the way."""
    if len(boxes) == 0:
        return goal
    b = np.asarray(boxes).reshape(-1, 6)
    lo, hi = b[:, :3] - margin, b[:, 3:] + margin
    s = segment_hits(pos, goal, lo, hi)
    first = int(np.argmin(s))
    if not np.isfinite(s[first]):
        return goal
    blo, bhi = lo[first:first + 1], hi[first:first + 1]
    ol, oh = blo[0] - margin, bhi[0] + margin
    hitp = pos + s[first] * (goal - pos)
    roof = np.array([hitp[0], hitp[1], oh[2] + 2.0])
    corners = [np.array([x, y, pos[2]]) for x, y in ((ol[0], ol[1]), (oh[0], ol[1]), (oh[0], oh[1]), (ol[0], oh[1]))]
    # corners inside another building's margin are no way round
    corners = [c for c in corners if not np.any(np.all((c >= lo) & (c <= hi), axis=1))]
    nodes = [pos, *corners, goal]
    n = len(nodes)
    # visibility of every node pair in one vectorized test (free[u, v]: no building between)
    pts = np.asarray(nodes)
    iu, iv = np.triu_indices(n, 1)
    blocked = np.isfinite(segment_hits(pts[iu][:, None, :], pts[iv][:, None, :], lo, hi)).any(axis=1)
    free = np.zeros((n, n), dtype=bool)
    free[iu, iv] = free[iv, iu] = ~blocked

    dist = np.full(n, np.inf)
    prev = np.full(n, -1)
    dist[0] = 0.0
    done = np.zeros(n, dtype=bool)
    for _ in range(n):
        u = int(np.argmin(np.where(done, np.inf, dist)))
        if not np.isfinite(dist[u]):
            break
        done[u] = True
        for v in range(n):
            if not done[v] and free[u, v]:
                d = dist[u] + float(np.linalg.norm(nodes[v] - nodes[u]))
                if d < dist[v]:
                    dist[v], prev[v] = d, u
    over = float(np.linalg.norm(roof - pos) + np.linalg.norm(goal - roof))
    if not np.isfinite(dist[-1]) or over < dist[-1]:
        return roof
    v = n - 1
    while prev[v] != 0:
        v = int(prev[v])
    if np.linalg.norm(nodes[v] - pos) < 3.0 and v != n - 1:
        # at a corner already: head for the node after it
        w = n - 1
        while prev[w] != v and prev[w] != -1:
            w = int(prev[w])
        return nodes[w]
    return nodes[v]


def preferred_velocity(pos: np.ndarray, goal: np.ndarray, p: ControllerParams) -> np.ndarray:
    d = goal - pos
    dist = float(np.linalg.norm(d))
    if dist < 1e-6:
        return np.zeros(3)
    speed = min(p.cruise_speed, dist / p.arrive_time)
    return d / dist * speed


_YAWS = np.radians([0, 15, -15, 35, -35, 60, -60, 90, -90, 120, -120, 150, -150, 180])
_SPEEDS = np.array([1.0, 0.7, 0.45, 0.2])


@lru_cache(maxsize=8)
def _fan(planar: bool) -> np.ndarray:
    """Unit-speed candidate directions relative to heading 0 (k, 3), each at every speed
    fraction (times v_max later). Cached: only a rotation remains per decision."""
    pitches = np.radians([0.0]) if planar else np.radians([0.0, 25.0, -25.0, 55.0, -55.0, 90.0])
    Y, P, S = np.meshgrid(_YAWS, pitches, _SPEEDS, indexing="ij")
    Y, P, S = Y.ravel(), P.ravel(), S.ravel()
    fan = np.stack([S * np.cos(P) * np.cos(Y), S * np.cos(P) * np.sin(Y), S * np.sin(P)], axis=1)
    # drop duplicates (straight up at every yaw)
    return np.unique(np.round(fan, 9), axis=0)


def goal_velocity(pos: np.ndarray, goal: np.ndarray, boxes: np.ndarray, p: ControllerParams) -> np.ndarray:
    """Preferred velocity: toward the goal, or toward the next detour point around a
    building in the way (at cruise speed, without the slow-down meant for the goal)."""
    target = route_target(pos, goal, boxes, p.obstacle_margin)
    return preferred_velocity(pos, goal, p) if target is goal else _cruise_towards(pos, target, goal, p)


def _cruise_towards(pos: np.ndarray, target: np.ndarray, goal: np.ndarray, p: ControllerParams) -> np.ndarray:
    """Cruise toward a detour point without the slow-down that is meant for the goal."""
    d = target - pos
    n = float(np.linalg.norm(d))
    return d / n * p.cruise_speed if n > 1e-6 else preferred_velocity(pos, goal, p)


def candidates(v_pref: np.ndarray, vel: np.ndarray, p: ControllerParams) -> np.ndarray:
    """Candidate velocities (m, 3): v_pref, the current velocity, hover and a fan of
    headings (and climb angles unless planar) at four speeds around the goal heading."""
    h = v_pref if v_pref[0] ** 2 + v_pref[1] ** 2 > 1e-12 else vel
    yaw = math.atan2(h[1], h[0])
    c, s = math.cos(yaw), math.sin(yaw)
    base = _fan(p.planar)
    fan = np.empty_like(base)
    fan[:, 0] = (c * base[:, 0] - s * base[:, 1]) * p.v_max
    fan[:, 1] = (s * base[:, 0] + c * base[:, 1]) * p.v_max
    fan[:, 2] = v_pref[2] if p.planar else base[:, 2] * p.v_max  # planar: hold the goal's altitude
    vz = vel.copy()
    if p.planar:
        vz[2] = 0.0
    return np.vstack([v_pref[None], vz[None], np.zeros((1, 3)), fan])


def time_to_collision(rel_pos: np.ndarray, rel_vel: np.ndarray, radius: float) -> np.ndarray:
    """Earliest t >= 0 with |rel_pos + rel_vel t| < radius. rel_pos (k, 3), rel_vel (m, k, 3)
    -> (m, k); inf if never. Inside the radius: 0 when closing, inf when opening."""
    a = np.einsum("mkd,mkd->mk", rel_vel, rel_vel)
    b = np.einsum("kd,mkd->mk", rel_pos, rel_vel)
    c = np.einsum("kd,kd->k", rel_pos, rel_pos) - radius ** 2
    disc = b * b - a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
    t = np.where((disc > 0) & (a > 1e-12) & (t >= 0), t, np.inf)
    inside = c[None, :] <= 0
    return np.where(inside, np.where(b < 0, 0.0, np.inf), t)


def ray_box_time(pos: np.ndarray, vels: np.ndarray, lo: np.ndarray, hi: np.ndarray, margin: float) -> np.ndarray:
    """Time for pos moving at each of vels (m, 3) to come within ``margin`` of each box
    (b, 3)/(b, 3) -> (m, b). Already within the margin: 0 for velocities that approach the
    box's nearest point, inf for those that move away from it."""
    lo_m, hi_m = lo - margin, hi + margin
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / vels[:, None, :]
        t1 = (lo_m[None] - pos) * inv
        t2 = (hi_m[None] - pos) * inv
    zero = vels[:, None, :] == 0
    in_slab = (pos >= lo_m) & (pos <= hi_m)
    tmin = np.where(zero, np.where(in_slab[None], -np.inf, np.inf), np.minimum(t1, t2))
    tmax = np.where(zero, np.where(in_slab[None], np.inf, -np.inf), np.maximum(t1, t2))
    t_enter = tmin.max(axis=2)
    t_exit = tmax.min(axis=2)
    t = np.where((t_enter <= t_exit) & (t_exit >= 0), np.maximum(t_enter, 0.0), np.inf)
    inside = np.all(in_slab, axis=1)[None, :]
    away = pos - np.clip(pos, lo, hi)
    deep = np.linalg.norm(away, axis=1) < 1e-9
    away[deep] = pos - (lo[deep] + hi[deep]) / 2
    outward = np.einsum("md,bd->mb", vels, away) > 0
    return np.where(inside, np.where(outward, np.inf, 0.0), t)


def choose_velocity(pos: np.ndarray, vel: np.ndarray, goal: np.ndarray, nbr_pos: np.ndarray, nbr_vel: np.ndarray,
                    boxes: np.ndarray, p: ControllerParams, avoid: bool = True, radius: np.ndarray | None = None,
                    v_pref: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """Velocity command and the time to collision of the chosen velocity (inf if free).

    Shapes: pos, vel, goal (3,); nbr_pos, nbr_vel (k, 3); boxes (b, 6); ``radius`` (k,)
    per-neighbour separation to keep (default ``p.safety_radius``); ``v_pref`` overrides
    the goal-seeking preferred velocity.
    """
    if v_pref is None:
        v_pref = goal_velocity(pos, goal, boxes, p) if avoid else preferred_velocity(pos, goal, p)
    if not avoid:
        return v_pref, math.inf
    cand = candidates(v_pref, vel, p)
    m = len(cand)
    tc = np.full(m, np.inf)
    if len(nbr_pos):
        rel_p = nbr_pos - pos
        rad = np.full(len(nbr_pos), p.safety_radius) if radius is None else np.asarray(radius, dtype=float)
        near = np.linalg.norm(rel_p, axis=1) < p.v_max * 2 * p.horizon + rad
        if near.any():
            rel_p = rel_p[near]
            rel_v = (2.0 * cand - vel)[:, None, :] - nbr_vel[near][None, :, :]
            tc = np.minimum(tc, time_to_collision(rel_p, -rel_v, rad[near]).min(axis=1))
    if len(boxes):
        b = np.asarray(boxes).reshape(-1, 6)
        lo, hi = b[:, :3], b[:, 3:]
        reach = p.v_max * p.horizon + p.obstacle_margin
        near = np.all((pos >= lo - reach) & (pos <= hi + reach), axis=1)
        if near.any():
            tc = np.minimum(tc, ray_box_time(pos, cand, lo[near], hi[near], p.obstacle_margin).min(axis=1))
    above = pos[2] - p.ground_margin
    with np.errstate(divide="ignore"):
        t_ground = np.where(cand[:, 2] < 0, np.maximum(above, 0.0) / -cand[:, 2], np.inf)
    tc = np.minimum(tc, t_ground)
    penalty = np.where(tc < p.horizon, p.weight / np.maximum(tc, 1e-3), 0.0)
    # a slight preference for turning right breaks head-on symmetry
    left = (v_pref[0] * cand[:, 1] - v_pref[1] * cand[:, 0]) > 1e-9
    dv = cand - v_pref
    cost = np.sqrt(np.einsum("md,md->m", dv, dv)) + penalty + 0.05 * left
    best = int(np.argmin(cost))
    return cand[best], float(tc[best])
