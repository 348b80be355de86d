"""ORCA peer: the PyPI ``pyrvo`` bindings of RVO2 (van den Berg et al.), a real,
independent implementation, used decentralised: each UAV builds an RVO2 simulator with
itself and the neighbours it knows, steps it once, and takes its own new velocity.

RVO2 is 2-D. In planar scenarios that is exact. In 3-D scenarios each UAV solves ORCA in
the horizontal slice at its altitude: neighbours within ``slice_m`` vertically are
agents, buildings taller than the UAV are polygon obstacles, and the vertical speed
tracks the goal's altitude separately.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class OrcaParams:
    """The ORCA peer's settings for this world: the best of ``hfgat bench orca-sweep`` on
    training seeds (``bench/results/orca-sweep.json``: the world's lag, acceleration limit
    and position noise). RVO2's usual 3 s horizon collided on 9 % of the UAVs there."""

    margin: float = 0.25
    """added to the body radius (half the controller's safety radius), m"""
    time_horizon: float = 8.0
    """how far ahead ORCA keeps velocities collision-free, s"""


def orca_velocity(pos: np.ndarray, vel: np.ndarray, v_pref: np.ndarray, nbr_pos: np.ndarray, nbr_vel: np.ndarray,
                  radius: float, v_max: float, dt: float, boxes: np.ndarray | None = None, goal_z: float | None = None,
                  time_horizon: float = 3.0, slice_m: float = 4.0, obstacle_margin: float = 2.0) -> np.ndarray:
    import pyrvo

    sim = pyrvo.RVOSimulator(dt, 60.0, 12, time_horizon, 2.0, radius, v_max)
    me = sim.add_agent((float(pos[0]), float(pos[1])))
    sim.set_agent_velocity(me, (float(vel[0]), float(vel[1])))
    sim.set_agent_pref_velocity(me, (float(v_pref[0]), float(v_pref[1])))
    for p, v in zip(nbr_pos, nbr_vel):
        if abs(p[2] - pos[2]) > slice_m:
            continue
        a = sim.add_agent((float(p[0]), float(p[1])))
        sim.set_agent_velocity(a, (float(v[0]), float(v[1])))
        sim.set_agent_pref_velocity(a, (float(v[0]), float(v[1])))
    if boxes is not None and len(boxes):
        near = False
        for b in np.asarray(boxes).reshape(-1, 6):
            if b[5] + obstacle_margin < pos[2] or np.hypot(*(np.clip(pos[:2], b[:2], b[3:5]) - pos[:2])) > 80.0:
                continue
            x0, y0, x1, y1 = b[0] - obstacle_margin, b[1] - obstacle_margin, b[3] + obstacle_margin, b[4] + obstacle_margin
            sim.add_obstacle([(x0, y0), (x1, y0), (x1, y1), (x0, y1)])  # counter-clockwise
            near = True
        if near:
            sim.process_obstacles()
    sim.do_step()
    nv = sim.get_agent_velocity(me)
    vz = v_pref[2] if goal_z is None else float(np.clip((goal_z - pos[2]) / 2.0, -3.0, 3.0))
    return np.array([nv.x, nv.y, vz])
