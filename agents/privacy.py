"""Layer-1 position privacy: reported positions carry Laplace-type noise in the spirit
of geo-indistinguishability (Andres et al. 2013): in d dimensions the noise has density
proportional to exp(-epsilon |x|), i.e. a uniform direction and a radius drawn from
Gamma(d, 1/epsilon). epsilon is per metre: at 0.5 the mean displacement is d / 0.5 m
(6 m in 3-D). Onboard sensor detections are not noised; only what a UAV broadcasts is."""

from __future__ import annotations

import numpy as np


def laplace_noise(rng: np.random.Generator, epsilon: float, dim: int = 3) -> np.ndarray:
    if epsilon <= 0:
        raise ValueError(f"epsilon must be > 0 (got {epsilon})")
    direction = rng.normal(size=dim)
    direction /= max(np.linalg.norm(direction), 1e-12)
    return direction * rng.gamma(dim, 1.0 / epsilon)


POSITION_EPSILON = 0.5
"""Laplace position privacy of every broadcast by default, per metre"""


def privatize(pos: np.ndarray, rng: np.random.Generator, epsilon: float | None, planar: bool = False) -> np.ndarray:
    """The position to broadcast (``epsilon`` None: no noise)."""
    if epsilon is None:
        return pos
    if planar:
        n = laplace_noise(rng, epsilon, 2)
        return pos + np.array([n[0], n[1], 0.0])
    return pos + laplace_noise(rng, epsilon, 3)
