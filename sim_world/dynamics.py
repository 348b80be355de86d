"""3-D point-mass multirotor, vectorized over UAVs (batch dimension first), no I/O.

The autopilot tracks a velocity command through a first-order lag (time constant
``tau``). The resulting acceleration demand is limited separately in the horizontal
plane (by thrust-to-weight and a tilt limit) and vertically (climb by the thrust
margin, descent by a set limit), and the autopilot compensates the drag of the *known*
mean wind only, so gusts act as a disturbance. Linear drag acts on air-relative
velocity. The ground speed is capped at ``v_max``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

G = 9.81


@dataclass(frozen=True)
class MultirotorParams:
    tau: float = 0.2
    """velocity-tracking time constant of the autopilot, s"""
    thrust_to_weight: float = 2.0
    """maximum thrust over weight"""
    max_tilt_deg: float = 35.0
    """tilt limit of the airframe, degrees"""
    descent_accel: float = 0.5 * G
    """largest downward acceleration the autopilot commands, m/s^2"""
    v_max: float = 12.0
    """speed cap, m/s"""
    drag: float = 0.1
    """linear drag coefficient per unit mass, 1/s"""

    def __post_init__(self) -> None:
        if self.tau <= 0 or self.thrust_to_weight <= 1 or self.v_max <= 0 or self.drag < 0:
            raise ValueError("need tau > 0, thrust_to_weight > 1, v_max > 0, drag >= 0")

    @property
    def a_horizontal_max(self) -> float:
        """Largest horizontal acceleration that still holds altitude."""
        return min(G * math.sqrt(self.thrust_to_weight ** 2 - 1.0), G * math.tan(math.radians(self.max_tilt_deg)))

    @property
    def a_up_max(self) -> float:
        return G * (self.thrust_to_weight - 1.0)


def clip_norm(x: np.ndarray, limit: float) -> np.ndarray:
    """Scale the rows of ``x`` (..., d) whose norm exceeds ``limit``."""
    n = np.linalg.norm(x, axis=-1, keepdims=True)
    return x * np.minimum(1.0, limit / np.maximum(n, 1e-12))


def commanded_accel(v: np.ndarray, vcmd: np.ndarray, wind_mean: np.ndarray, p: MultirotorParams) -> np.ndarray:
    """Autopilot acceleration demand, limited. Shapes: v, vcmd (n, 3); wind_mean (3,)."""
    vcmd = clip_norm(vcmd, p.v_max)
    a = (vcmd - v) / p.tau + p.drag * (v - wind_mean)
    a_h = clip_norm(a[:, :2], p.a_horizontal_max)
    a_z = np.clip(a[:, 2], -p.descent_accel, p.a_up_max)
    return np.concatenate([a_h, a_z[:, None]], axis=1)


def derivative(v: np.ndarray, vcmd: np.ndarray, wind: np.ndarray, wind_mean: np.ndarray,
               p: MultirotorParams) -> tuple[np.ndarray, np.ndarray]:
    """(dp/dt, dv/dt) for positions and velocities (n, 3) under true wind ``wind`` (n, 3)."""
    return v, commanded_accel(v, vcmd, wind_mean, p) - p.drag * (v - wind)


def step(pos: np.ndarray, vel: np.ndarray, vcmd: np.ndarray, wind: np.ndarray, wind_mean: np.ndarray,
         p: MultirotorParams, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """One semi-implicit Euler step; returns new (pos, vel). Pure."""
    _, acc = derivative(vel, vcmd, wind, wind_mean, p)
    vel2 = clip_norm(vel + acc * dt, p.v_max)
    pos2 = pos + 0.5 * (vel + vel2) * dt
    return pos2, vel2


@dataclass(frozen=True)
class WindParams:
    mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """constant wind, m/s (x, y, z)"""
    gust_sigma: float = 0.5
    """RMS gust speed per axis, m/s"""
    gust_length: float = 50.0
    """turbulence length scale L, m"""


class Gusts:
    """Dryden-style gusts: per UAV and axis a first-order Gauss-Markov process whose
    correlation time is L / V (the Dryden model's first-order form), seeded."""

    def __init__(self, n: int, params: WindParams, rng: np.random.Generator) -> None:
        self.p = params
        self.rng = rng
        self.g = rng.normal(0.0, params.gust_sigma, size=(n, 3)) if params.gust_sigma > 0 else np.zeros((n, 3))

    def sample(self, airspeed: np.ndarray, dt: float) -> np.ndarray:
        """Advance by dt and return the true wind (n, 3) = mean + gust."""
        if self.p.gust_sigma > 0:
            v = np.maximum(airspeed, 1.0)[:, None]
            a = np.exp(-v * dt / self.p.gust_length)
            self.g = a * self.g + self.p.gust_sigma * np.sqrt(1.0 - a * a) * self.rng.normal(size=self.g.shape)
        return np.asarray(self.p.mean)[None, :] + self.g
