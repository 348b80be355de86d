"""``swap``: antipodal swap on a circle (planar) or a sphere; every path crosses the centre."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hfgat.config import require

from .base import Scenario, jitter

DESCRIPTION = "antipodal swap on a circle or sphere: every UAV flies to the opposite point"


@dataclass(frozen=True)
class Params:
    shape: str = "circle"
    """"circle" (planar, at ``altitude``) or "sphere" (3-D, Fibonacci points)"""
    radius: float = 0.0
    """radius, m; 0 picks one from the UAV count and ``spacing``"""
    spacing: float = 8.0
    """arc spacing between neighbours on the circle when radius is 0, m"""
    altitude: float = 50.0
    """altitude of the circle / centre of the sphere, m"""
    cruise_speed: float = 6.0
    """cruise speed, m/s"""

    def __post_init__(self) -> None:
        require(self.shape in ("circle", "sphere"), "params.shape", f"expected 'circle' or 'sphere' (got {self.shape!r})")
        require(self.radius >= 0 and self.spacing > 0, "params", "radius must be >= 0 and spacing > 0")
        require(self.cruise_speed > 0, "params.cruise_speed", "expected > 0")


def generate(n: int, rng: np.random.Generator, p: Params) -> Scenario:
    if p.shape == "circle":
        r = p.radius or max(20.0, n * p.spacing / (2 * math.pi))
        a = 2 * math.pi * np.arange(n) / n
        unit = np.stack([np.cos(a), np.sin(a), np.zeros(n)], axis=1)
    else:
        r = p.radius or max(20.0, math.sqrt(n * p.spacing ** 2 / (4 * math.pi)))
        k = np.arange(n) + 0.5
        phi = np.arccos(1 - 2 * k / n)
        th = math.pi * (1 + 5 ** 0.5) * k
        unit = np.stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)], axis=1)
    centre = np.array([0.0, 0.0, max(p.altitude, r + 10.0) if p.shape == "sphere" else p.altitude])
    noise = jitter(rng, n, 0.3)
    if p.shape == "circle":
        noise[:, 2] = 0.0
    starts = centre + r * unit + noise
    goals = centre - r * unit
    return Scenario("swap", starts, goals, np.zeros((0, 6)), planar=p.shape == "circle", cruise_speed=p.cruise_speed)
