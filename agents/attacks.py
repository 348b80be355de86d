"""Byzantine behaviours of a UAV, as pure functions.

Gradient attacks turn the honest update a Byzantine UAV computed (and, for the
colluding attacks, the honest updates the colluders computed on their own data) into
the update it sends. ``labelflip`` acts on the data instead (the UAV trains on
flipped labels). Radio attacks change what the UAV broadcasts about itself.
"""

from __future__ import annotations

import math
import statistics

import numpy as np

GRADIENT_ATTACKS = ("signflip", "scale", "gaussian", "labelflip", "alie", "ipm")
RADIO_ATTACKS = ("false-position",)
ATTACKS = GRADIENT_ATTACKS + RADIO_ATTACKS


def signflip(g: np.ndarray) -> np.ndarray:
    return -g


def scale(g: np.ndarray, factor: float = 50.0) -> np.ndarray:
    return factor * g


def gaussian(g: np.ndarray, rng: np.random.Generator, sigma: float = 10.0) -> np.ndarray:
    return rng.normal(0.0, sigma, size=g.shape)


def alie_z(n: int, f: int) -> float:
    """Baruch et al. 2019, 'A little is enough': z_max with s = floor(n/2 + 1) - f
    supporters needed, z = Phi^-1((n - s) / n)."""
    s = math.floor(n / 2 + 1) - f
    q = (n - s) / n
    if not 0.0 < q < 1.0:               # no supporters needed, or more than n
        return math.inf if q >= 1.0 else -math.inf
    # the standard library's normal quantile (within 1e-15 of scipy's), so that no UAV
    # process loads scipy.stats (0.9 s of every run's start)
    return statistics.NormalDist().inv_cdf(q)


def alie(honest: np.ndarray, n: int, f: int) -> np.ndarray:
    """mu - z sigma of the colluders' honest updates, per coordinate (within the spread
    of honest values, so filters based on distance do not see it)."""
    h = np.asarray(honest)
    return h.mean(axis=0) - alie_z(n, f) * h.std(axis=0)


def ipm(honest: np.ndarray, epsilon: float = 0.5) -> np.ndarray:
    """Xie et al. 2020, inner-product manipulation: -epsilon times the honest mean, so the
    aggregate's inner product with the true gradient turns negative."""
    return -epsilon * np.asarray(honest).mean(axis=0)


def flip_labels(y: np.ndarray) -> np.ndarray:
    return 1.0 - np.asarray(y)


def false_position(true_pos: np.ndarray, t: float, rng: np.random.Generator, mode: str,
                   target: np.ndarray | None = None, offset: float = 40.0) -> np.ndarray:
    """What a lying UAV broadcasts as its position.

    offset: a constant displacement; jump: a fresh random jump every report; ghost: a
    phantom on a collision course with ``target`` (the victim's position), closing in."""
    if mode == "offset":
        return true_pos + np.array([offset, -offset, 0.0])
    if mode == "jump":
        return true_pos + rng.normal(0.0, offset, 3)
    if mode == "ghost":
        if target is None:
            return true_pos
        d = true_pos - target
        return target + d * 0.5  # appears halfway to the victim, on the line between them
    raise ValueError(f"false-position mode must be offset, jump or ghost (got {mode!r})")
