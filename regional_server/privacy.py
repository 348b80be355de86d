"""Differential privacy of the UAVs' updates: clipping, the Gaussian mechanism calibrated
to a per-release epsilon, and a Renyi-DP accountant of the total (epsilon, delta) over a
run, with a privacy filter that stops releases once a total budget is spent.

Each release is a clipped update g with |g| <= C, so two possible inputs differ by at
most 2C (local DP, replace-one); the Gaussian mechanism with noise std sigma has RDP
eps(a) = a (2C)^2 / (2 sigma^2) at every order a > 1 (Mironov 2017), RDP composes by
addition, and (eps, delta)-DP follows from eps = min_a RDP(a) + log(1/delta) / (a - 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

ORDERS = tuple([1.25, 1.5, 1.75, 2, 2.5, 3, 4, 5, 6, 8, 10, 12, 16, 20, 24, 32, 48, 64, 96, 128, 256])


def clip(g: np.ndarray, c: float) -> np.ndarray:
    n = float(np.linalg.norm(g))
    return g if n <= c else g * (c / n)


def gaussian_sigma(epsilon: float, delta: float, sensitivity: float) -> float:
    """Noise std of the classical Gaussian mechanism for one (epsilon, delta) release
    (Dwork and Roth, Thm A.1: sigma = Delta sqrt(2 ln(1.25 / delta)) / epsilon)."""
    if epsilon <= 0 or not 0 < delta < 1:
        raise ValueError(f"need epsilon > 0 and 0 < delta < 1 (got {epsilon}, {delta})")
    return sensitivity * math.sqrt(2.0 * math.log(1.25 / delta)) / epsilon


def rdp_gaussian(sigma: float, sensitivity: float, orders=ORDERS) -> np.ndarray:
    return np.asarray(orders) * sensitivity ** 2 / (2.0 * sigma ** 2)


def rdp_to_dp(rdp: np.ndarray, delta: float, orders=ORDERS) -> float:
    a = np.asarray(orders)
    return float(np.min(rdp + math.log(1.0 / delta) / (a - 1.0)))


@dataclass
class Accountant:
    """RDP accountant and privacy filter of one UAV."""

    delta: float = 1e-5
    budget: float | None = None
    """total epsilon the UAV may spend (None: no filter)"""
    rdp: np.ndarray = field(default_factory=lambda: np.zeros(len(ORDERS)))
    releases: int = 0

    @property
    def epsilon(self) -> float:
        return rdp_to_dp(self.rdp, self.delta) if self.releases else 0.0

    def can_release(self, sigma: float, sensitivity: float) -> bool:
        if self.budget is None:
            return True
        return rdp_to_dp(self.rdp + rdp_gaussian(sigma, sensitivity), self.delta) <= self.budget

    def spend(self, sigma: float, sensitivity: float) -> None:
        self.rdp = self.rdp + rdp_gaussian(sigma, sensitivity)
        self.releases += 1


def privatize_update(g: np.ndarray, c: float, epsilon: float, delta: float, rng: np.random.Generator,
                     acct: Accountant) -> np.ndarray | None:
    """Clip, add Gaussian noise for this release's epsilon, account it; None if the
    privacy filter refuses the release."""
    sens = 2.0 * c
    sigma = gaussian_sigma(epsilon, delta, sens)
    if not acct.can_release(sigma, sens):
        return None
    acct.spend(sigma, sens)
    return clip(g, c) + rng.normal(0.0, sigma, size=g.shape)
