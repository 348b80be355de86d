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
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from .aggregate import epsilon_adaptive

RELEASE_CLIP = 0.1
"""the clipping norm C of every release (agents.federated says why 0.1): public, part of
the protocol, so a server knows the noise std of a release from its epsilon"""
RELEASE_DELTA = 1e-5
"""the delta of every release and of the accountants"""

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


def release_sigma(epsilon: float | None, clip: float = RELEASE_CLIP, delta: float = RELEASE_DELTA) -> float:
    """The noise std of one release at ``epsilon`` (None or 0: a release without noise)."""
    return gaussian_sigma(epsilon, delta, 2.0 * clip) if epsilon else 0.0


def parse_dp(text: str) -> tuple[str, float | None]:
    """'adaptive' | 'static:<eps>' | 'off' -> (mode, epsilon)."""
    if text in ("adaptive", "off"):
        return text, None
    mode, _, eps = text.partition(":")
    try:
        value = float(eps)
    except ValueError:
        value = -1.0
    if mode != "static" or not 0 < value < math.inf:
        from hfgat.errors import ConfigError

        raise ConfigError(f"--dp: expected adaptive, off or static:<epsilon > 0> (got {text!r})")
    return "static", value


@dataclass
class ReleasePolicy:
    """The release epsilons a region's privacy mode allows, as its server checks them: 0
    (no noise) with ``off``, the one epsilon with ``static:<eps>``, and with ``adaptive``
    eq. 5 of one of the last ``window`` threat scores published to the region (a UAV
    releases at the one it last heard, which may be a few publications old). A declared
    epsilon sets the noise std that the norm tests divide by, so it must be one the UAV
    was told to use: else an attacker could declare a small epsilon to pass off a scaled
    update as a noisier release."""

    dp: str = "adaptive"
    window: int = 10
    mode: str = field(init=False)
    eps: float | None = field(init=False)
    heard: deque = field(init=False)

    def __post_init__(self) -> None:
        self.mode, self.eps = parse_dp(self.dp)
        self.heard = deque([0.0], maxlen=self.window)      # the UAVs' threat before the first publication

    def hear(self, theta: float) -> None:
        self.heard.append(float(theta))

    def check(self, epsilon: float) -> str | None:
        """None if ``epsilon`` is allowed now, else why not."""
        if self.mode == "off":
            return None if epsilon == 0 else f"release epsilon {epsilon:g}: this region releases without noise (0)"
        if self.mode == "static":
            return None if math.isclose(epsilon, self.eps, rel_tol=1e-6) else \
                f"release epsilon {epsilon:g}: this region's is static {self.eps:g}"
        allowed = [epsilon_adaptive(min(max(t, 0.0), 1.0)) for t in self.heard]
        lo, hi = min(allowed), max(allowed)
        if lo * (1 - 1e-6) <= epsilon <= hi * (1 + 1e-6):
            return None
        return f"release epsilon {epsilon:g}: the region's threat scores allowed {lo:.4g} to {hi:.4g}"
