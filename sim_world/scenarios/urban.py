"""``urban``: random start/goal pairs in a 1 km cube with buildings as box obstacles."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hfgat.config import require

from .base import Scenario

DESCRIPTION = "random start/goal pairs in a 1 km cube among building boxes"


@dataclass(frozen=True)
class Params:
    size: float = 1000.0
    """edge of the cube, m"""
    buildings: int = 25
    """number of building boxes"""
    building_footprint: tuple[float, float] = (30.0, 90.0)
    """range of building edge lengths, m"""
    building_height: tuple[float, float] = (40.0, 160.0)
    """range of building heights, m"""
    altitude: tuple[float, float] = (30.0, 200.0)
    """range of start and goal altitudes, m"""
    min_trip: float = 300.0
    """shortest start-goal distance, m"""
    clearance: float = 15.0
    """free distance around starts and goals, m"""
    cruise_speed: float = 10.0
    """cruise speed, m/s"""

    def __post_init__(self) -> None:
        require(self.size >= 100, "params.size", f"expected >= 100 m (got {self.size})")
        require(self.buildings >= 0, "params.buildings", f"expected >= 0 (got {self.buildings})")
        require(0 < self.building_footprint[0] <= self.building_footprint[1], "params.building_footprint", "expected [min, max] with 0 < min <= max")
        require(0 < self.building_height[0] <= self.building_height[1], "params.building_height", "expected [min, max] with 0 < min <= max")
        require(0 < self.altitude[0] <= self.altitude[1] <= self.size, "params.altitude", "expected [min, max] within the cube")
        require(0 <= self.min_trip < self.size, "params.min_trip", "expected in [0, size)")
        require(self.cruise_speed > 0, "params.cruise_speed", "expected > 0")


def _free(points: np.ndarray, boxes: np.ndarray, clearance: float) -> np.ndarray:
    if len(boxes) == 0:
        return np.ones(len(points), dtype=bool)
    lo, hi = boxes[None, :, :3] - clearance, boxes[None, :, 3:] + clearance
    inside = np.all((points[:, None, :] >= lo) & (points[:, None, :] <= hi), axis=2)
    return ~inside.any(axis=1)


def _draw_points(rng, n, p: Params, boxes, taken: list[np.ndarray]) -> np.ndarray:
    half = p.size / 2
    out: list[np.ndarray] = []
    for _ in range(2000):
        cand = np.column_stack([rng.uniform(-half + 20, half - 20, 4 * n), rng.uniform(-half + 20, half - 20, 4 * n),
                                rng.uniform(p.altitude[0], p.altitude[1], 4 * n)])
        cand = cand[_free(cand, boxes, p.clearance)]
        for c in cand:
            others = out + taken
            if not others or np.min(np.linalg.norm(np.asarray(others) - c, axis=1)) > p.clearance:
                out.append(c)
                if len(out) == n:
                    return np.asarray(out)
    raise ValueError(f"urban: could not place {n} UAVs with {p.clearance} m clearance; lower the count or the clearance")


def generate(n: int, rng: np.random.Generator, p: Params) -> Scenario:
    half = p.size / 2
    boxes = []
    for _ in range(p.buildings):
        w, d = rng.uniform(*p.building_footprint, 2)
        x, y = rng.uniform(-half + w, half - w), rng.uniform(-half + d, half - d)
        h = rng.uniform(*p.building_height)
        boxes.append([x - w / 2, y - d / 2, 0.0, x + w / 2, y + d / 2, h])
    boxes = np.asarray(boxes, dtype=float).reshape(-1, 6)
    starts = _draw_points(rng, n, p, boxes, [])
    goals = np.zeros_like(starts)
    placed: list[np.ndarray] = []
    for i in range(n):
        for _ in range(500):
            g = _draw_points(rng, 1, p, boxes, placed)[0]
            if np.linalg.norm(g - starts[i]) >= p.min_trip:
                break
        goals[i] = g
        placed.append(g)
    return Scenario("urban", starts, goals, boxes, planar=False, cruise_speed=p.cruise_speed)
