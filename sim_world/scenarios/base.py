"""What every scenario produces: start and goal positions, obstacle boxes, flags."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Scenario:
    name: str
    starts: np.ndarray
    """(n, 3) start positions, m"""
    goals: np.ndarray
    """(n, 3) goal positions, m"""
    boxes: np.ndarray
    """(b, 6) axis-aligned obstacles [xmin, ymin, zmin, xmax, ymax, zmax], m"""
    planar: bool = False
    """True when every start and goal share one altitude (2-D methods apply)"""
    cruise_speed: float = 8.0
    """suggested cruise speed, m/s"""

    @property
    def n(self) -> int:
        return len(self.starts)

    def to_dict(self) -> dict:
        return {"name": self.name, "starts": self.starts.tolist(), "goals": self.goals.tolist(),
                "boxes": self.boxes.tolist(), "planar": self.planar, "cruise_speed": self.cruise_speed}


def jitter(rng: np.random.Generator, n: int, sigma: float) -> np.ndarray:
    """Small seeded position noise that breaks perfect symmetry."""
    return rng.normal(0.0, sigma, (n, 3))
