"""``crossing``: two or more flows of UAVs in lanes that cross at the origin."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hfgat.config import require

from .base import Scenario, jitter

DESCRIPTION = "flows of UAVs in lanes that cross at the origin at equal angles"


@dataclass(frozen=True)
class Params:
    flows: int = 2
    """number of flows (2: perpendicular, 3: 60 degrees apart, ...)"""
    lanes: int = 3
    """parallel lanes per flow"""
    lane_spacing: float = 10.0
    """distance between lanes, m"""
    spacing: float = 15.0
    """distance between UAVs along a lane, m"""
    approach: float = 80.0
    """distance from the first UAV of a lane to the crossing, m"""
    altitude: float = 50.0
    """altitude, m"""
    cruise_speed: float = 8.0
    """cruise speed, m/s"""

    def __post_init__(self) -> None:
        require(self.flows >= 2, "params.flows", f"expected >= 2 (got {self.flows})")
        require(self.lanes >= 1, "params.lanes", f"expected >= 1 (got {self.lanes})")
        require(min(self.lane_spacing, self.spacing, self.approach, self.cruise_speed) > 0, "params", "spacings, approach and speed must be > 0")


def generate(n: int, rng: np.random.Generator, p: Params) -> Scenario:
    starts, goals = [], []
    for i in range(n):
        flow = i % p.flows
        slot = i // p.flows
        lane = slot % p.lanes
        rank = slot // p.lanes
        a = math.pi * flow / p.flows
        d = np.array([math.cos(a), math.sin(a), 0.0])
        side = np.array([-d[1], d[0], 0.0])
        off = (lane - (p.lanes - 1) / 2) * p.lane_spacing
        s = -(p.approach + rank * p.spacing) * d + off * side
        starts.append(s)
        goals.append(s + 2 * (p.approach + rank * p.spacing) * d)
    starts = np.asarray(starts).reshape(-1, 3) + np.array([0, 0, p.altitude])
    goals = np.asarray(goals).reshape(-1, 3) + np.array([0, 0, p.altitude])
    noise = jitter(rng, n, 0.3)
    noise[:, 2] = 0
    return Scenario("crossing", starts + noise, goals, np.zeros((0, 6)), planar=True, cruise_speed=p.cruise_speed)
