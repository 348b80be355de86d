"""Onboard sensing: own state with noise (GNSS/INS-like) and detections of neighbours
within the sensor range (lidar/camera-like: position and velocity with noise, no identity)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hfgat.config import require


@dataclass(frozen=True)
class SensorParams:
    own_pos_sigma: float = 0.05
    """own position noise (1 sigma per axis), m"""
    own_vel_sigma: float = 0.05
    """own velocity noise, m/s"""
    range_m: float = 60.0
    """detection range of neighbours, m"""
    pos_sigma: float = 0.15
    """neighbour position noise, m"""
    vel_sigma: float = 0.2
    """neighbour velocity noise, m/s"""
    max_detections: int = 12
    """at most this many nearest detections per UAV"""

    def __post_init__(self) -> None:
        require(self.range_m > 0, "sensors.range_m", f"expected > 0 (got {self.range_m})")
        require(min(self.own_pos_sigma, self.own_vel_sigma, self.pos_sigma, self.vel_sigma) >= 0,
                "sensors", "noise sigmas must be >= 0")
        require(self.max_detections >= 0, "sensors.max_detections", f"expected >= 0 (got {self.max_detections})")


def sense(pos: np.ndarray, vel: np.ndarray, observers: np.ndarray, visible: np.ndarray,
          p: SensorParams, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """Noisy own state of each observer and its detections.

    Shapes: pos, vel (n, 3); observers: indices (m,); visible: mask (n,) of UAVs that can
    be detected. Returns own_pos (m, 3), own_vel (m, 3) and per observer an array
    (d, 7) of detected [track id, position, velocity] rows. The track id is the
    detected UAV's id: the simulation stands in for a perfect onboard tracker.
    """
    m = len(observers)
    own_p = pos[observers] + rng.normal(0.0, p.own_pos_sigma, (m, 3))
    own_v = vel[observers] + rng.normal(0.0, p.own_vel_sigma, (m, 3))
    det: list[np.ndarray] = [np.zeros((0, 7)) for _ in range(m)]
    cand = np.nonzero(visible)[0]
    if len(cand) == 0 or p.max_detections == 0 or m == 0:
        return own_p, own_v, det
    from scipy.spatial import cKDTree     # here: a command that only checks its options never loads scipy
    tree = cKDTree(pos[cand])
    k = min(p.max_detections + 1, len(cand))
    dist, idx = tree.query(pos[observers], k=k, distance_upper_bound=p.range_m)
    dist = np.asarray(dist).reshape(m, k)
    idx = np.asarray(idx).reshape(m, k)
    for row, o in enumerate(observers):
        ok = np.isfinite(dist[row])
        j = cand[idx[row][ok]]
        j = j[j != o][: p.max_detections]
        if len(j):
            noise = np.concatenate([rng.normal(0, p.pos_sigma, (len(j), 3)), rng.normal(0, p.vel_sigma, (len(j), 3))], axis=1)
            det[row] = np.concatenate([j[:, None].astype(float), pos[j] + noise[:, :3], vel[j] + noise[:, 3:]], axis=1)
    return own_p, own_v, det
