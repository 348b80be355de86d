"""``random``: random start/goal pairs in a square at one altitude, no obstacles (planar,
so 2-D methods such as ORCA apply)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hfgat.config import require

from .base import Scenario

DESCRIPTION = "random start/goal pairs in a square at one altitude (planar, no obstacles)"


@dataclass(frozen=True)
class Params:
    size: float = 0.0
    """edge of the square, m; 0 picks one from the UAV count and ``density``"""
    density: float = 120.0
    """UAVs per km^2 when size is 0"""
    altitude: float = 50.0
    """altitude, m"""
    min_trip: float = 0.5
    """shortest start-goal distance as a fraction of the edge"""
    clearance: float = 8.0
    """minimum distance between starts (and between goals), m"""
    cruise_speed: float = 8.0
    """cruise speed, m/s"""

    def __post_init__(self) -> None:
        require(self.size >= 0 and self.density > 0, "params", "size must be >= 0 and density > 0")
        require(0 <= self.min_trip < 1, "params.min_trip", "expected a fraction in [0, 1)")
        require(self.clearance > 0 and self.cruise_speed > 0, "params", "clearance and cruise_speed must be > 0")


def _spread(rng, n, half, clearance, tries=200):
    pts: list[np.ndarray] = []
    for _ in range(n * tries):
        c = rng.uniform(-half, half, 2)
        if not pts or np.min(np.linalg.norm(np.asarray(pts) - c, axis=1)) > clearance:
            pts.append(c)
            if len(pts) == n:
                return np.asarray(pts)
    raise ValueError(f"random: could not place {n} UAVs {clearance} m apart; lower the density or clearance")


def generate(n: int, rng: np.random.Generator, p: Params) -> Scenario:
    size = p.size or max(200.0, 1000.0 * np.sqrt(n / p.density))
    half = size / 2
    starts = _spread(rng, n, half, p.clearance)
    goals = np.zeros_like(starts)
    taken: list[np.ndarray] = []
    for i in range(n):
        for _ in range(2000):
            g = rng.uniform(-half, half, 2)
            if np.linalg.norm(g - starts[i]) >= p.min_trip * size and (
                    not taken or np.min(np.linalg.norm(np.asarray(taken) - g, axis=1)) > p.clearance):
                break
        goals[i] = g
        taken.append(g)
    z = np.full((n, 1), p.altitude)
    return Scenario("random", np.hstack([starts, z]), np.hstack([goals, z]), np.zeros((0, 6)), planar=True,
                    cruise_speed=p.cruise_speed)
