"""The radio channel: every UAV broadcast passes through it.

Per (sender, receiver) pair within communication range: loss probability
``base_loss + (1 - base_loss) * distance_loss * (d / range)^2``, raised to
``zone.loss`` when either end is inside a jamming zone and to 1 across an active
partition; latency ``latency + U(0, jitter)``. A fault schedule changes loss, latency,
jitter or the partition at given times. Each receiver listens to a bounded neighbourhood
(its ``max_neighbours`` nearest senders in range), so per-UAV traffic is O(k), not O(n).
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, replace

import numpy as np

from hfgat.config import require


@dataclass(frozen=True)
class JammingZone:
    center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """centre of the jammed sphere, m"""
    radius: float = 100.0
    """radius, m"""
    loss: float = 0.9
    """loss probability of a link with an end inside the zone"""

    def __post_init__(self) -> None:
        require(self.radius > 0, "jamming.radius", f"expected > 0 (got {self.radius})")
        require(0.0 <= self.loss <= 1.0, "jamming.loss", f"expected a probability in [0, 1] (got {self.loss})")


@dataclass(frozen=True)
class Fault:
    """A change of the channel at time ``at``; fields left at their sentinel keep their value."""

    at: float = 0.0
    """simulation time of the change, s"""
    base_loss: float = -1.0
    """new base loss probability (-1: unchanged)"""
    latency_ms: float = -1.0
    """new base latency, ms (-1: unchanged)"""
    jitter_ms: float = -1.0
    """new jitter, ms (-1: unchanged)"""
    partition: str = ""
    """"x:0" cuts links across the plane x = 0 (also y:, z:); "none" heals; "" unchanged"""

    def __post_init__(self) -> None:
        require(self.at >= 0, "faults.at", f"expected >= 0 s (got {self.at})")
        require(self.base_loss == -1.0 or 0.0 <= self.base_loss <= 1.0, "faults.base_loss",
                f"expected a probability in [0, 1] or -1 (got {self.base_loss})")
        if self.partition not in ("", "none"):
            parse_partition(self.partition)


def parse_partition(text: str) -> tuple[int, float] | None:
    """'x:12.5' -> (0, 12.5); 'none' -> None."""
    if text == "none":
        return None
    axis, _, at = text.partition(":")
    try:
        value = float(at)
    except ValueError:
        value = None
    require(axis in ("x", "y", "z") and value is not None, "faults.partition",
            f"expected 'x:<m>', 'y:<m>', 'z:<m>' or 'none' (got {text!r})")
    return "xyz".index(axis), value


@dataclass(frozen=True)
class RadioParams:
    range_m: float = 1000.0
    """communication range, m"""
    base_loss: float = 0.01
    """loss probability of every link"""
    distance_loss: float = 0.1
    """extra loss at the range limit (quadratic in distance)"""
    latency_ms: float = 5.0
    """base latency, ms"""
    jitter_ms: float = 5.0
    """uniform jitter added to the latency, ms"""
    max_neighbours: int = 16
    """a receiver listens to at most this many nearest senders"""
    jamming: tuple[JammingZone, ...] = ()
    """jamming zones"""

    def __post_init__(self) -> None:
        require(self.range_m > 0, "radio.range_m", f"expected > 0 (got {self.range_m})")
        require(0.0 <= self.base_loss <= 1.0, "radio.base_loss", f"expected a probability in [0, 1] (got {self.base_loss})")
        require(0.0 <= self.distance_loss <= 1.0, "radio.distance_loss", f"expected [0, 1] (got {self.distance_loss})")
        require(self.latency_ms >= 0 and self.jitter_ms >= 0, "radio", "latency_ms and jitter_ms must be >= 0")
        require(self.max_neighbours >= 1, "radio.max_neighbours", f"expected >= 1 (got {self.max_neighbours})")


def loss_probability(d: np.ndarray, p: RadioParams) -> np.ndarray:
    """Distance-dependent loss for links of length d (no jamming, no partition)."""
    frac = np.clip(np.asarray(d, dtype=float) / p.range_m, 0.0, 1.0)
    return np.clip(p.base_loss + (1.0 - p.base_loss) * p.distance_loss * frac ** 2, 0.0, 1.0)


class Channel:
    """Stateful channel: ``transmit`` schedules deliveries, ``deliver`` pops those due."""

    def __init__(self, params: RadioParams, faults: tuple[Fault, ...], rng: np.random.Generator) -> None:
        self.p = params
        self.faults = sorted(faults, key=lambda f: f.at)
        self.rng = rng
        self.partition: tuple[int, float] | None = None
        self._queue: list[tuple[float, int, int, object]] = []
        self._seq = 0
        self.sent = 0
        self.lost = 0
        self.delivered = 0

    def apply_faults(self, t: float) -> None:
        while self.faults and self.faults[0].at <= t:
            f = self.faults.pop(0)
            changes = {}
            if f.base_loss >= 0:
                changes["base_loss"] = f.base_loss
            if f.latency_ms >= 0:
                changes["latency_ms"] = f.latency_ms
            if f.jitter_ms >= 0:
                changes["jitter_ms"] = f.jitter_ms
            if changes:
                self.p = replace(self.p, **changes)
            if f.partition:
                self.partition = parse_partition(f.partition)

    def link_loss(self, ps: np.ndarray, pr: np.ndarray) -> np.ndarray:
        """Loss probability of links from positions ps to pr (m, 3) each."""
        loss = loss_probability(np.linalg.norm(ps - pr, axis=1), self.p)
        for z in self.p.jamming:
            c = np.asarray(z.center)
            inside = (np.linalg.norm(ps - c, axis=1) < z.radius) | (np.linalg.norm(pr - c, axis=1) < z.radius)
            loss = np.where(inside, np.maximum(loss, z.loss), loss)
        if self.partition is not None:
            axis, at = self.partition
            loss = np.where((ps[:, axis] < at) != (pr[:, axis] < at), 1.0, loss)
        return loss

    def transmit(self, t: float, senders: np.ndarray, positions: np.ndarray, payloads: list, receivers_alive: np.ndarray,
                 extra: np.ndarray | None = None) -> None:
        """Broadcast ``payloads[k]`` of UAV ``senders[k]`` at time t. ``positions`` are the
        true positions of all UAVs (n, 3); ``receivers_alive`` a mask of UAVs that listen;
        ``extra`` (m, 2) [receiver, sender] links a receiver also listens to beyond its
        nearest senders (its region's coordinator), still subject to range and loss."""
        self.apply_faults(t)
        if len(senders) == 0:
            return
        listeners = np.nonzero(receivers_alive)[0]
        if len(listeners) == 0:
            return
        senders = np.asarray(senders)
        from scipy.spatial import cKDTree     # here: a command that only checks its options never loads scipy
        tree = cKDTree(positions[senders])
        kq = min(self.p.max_neighbours + 1, len(senders))
        dist, idx = tree.query(positions[listeners], k=kq, distance_upper_bound=self.p.range_m)
        dist = np.asarray(dist).reshape(len(listeners), kq)
        idx = np.asarray(idx).reshape(len(listeners), kq)
        rows, cols = np.nonzero(np.isfinite(dist))
        r = listeners[rows]
        s = senders[idx[rows, cols]]
        keep = r != s
        r, s = r[keep], s[keep]
        # each receiver keeps at most max_neighbours senders (nearest first, self removed)
        order = np.lexsort((dist[rows, cols][keep], r))
        r, s = r[order], s[order]
        first = np.r_[0, np.nonzero(np.diff(r))[0] + 1]
        rank = np.arange(len(r)) - np.repeat(first, np.diff(np.r_[first, len(r)]))
        ok = rank < self.p.max_neighbours
        r, s = r[ok], s[ok]
        if extra is not None and len(extra):
            ex = np.asarray(extra, dtype=int).reshape(-1, 2)
            ex = ex[receivers_alive[ex[:, 0]] & np.isin(ex[:, 1], senders) & (ex[:, 0] != ex[:, 1])]
            ex = ex[np.linalg.norm(positions[ex[:, 0]] - positions[ex[:, 1]], axis=1) <= self.p.range_m]
            have = set(zip(r.tolist(), s.tolist()))
            ex = np.array([e for e in ex.tolist() if tuple(e) not in have], dtype=int).reshape(-1, 2)
            r, s = np.r_[r, ex[:, 0]], np.r_[s, ex[:, 1]]
        self.sent += len(r)
        if len(r) == 0:
            return
        lost = self.rng.random(len(r)) < self.link_loss(positions[s], positions[r])
        self.lost += int(lost.sum())
        r, s = r[~lost], s[~lost]
        delay = (self.p.latency_ms + self.rng.random(len(r)) * self.p.jitter_ms) / 1000.0
        slot = {int(u): k for k, u in enumerate(senders)}
        for recv, send, dl in zip(r.tolist(), s.tolist(), delay.tolist()):
            self._seq += 1
            heapq.heappush(self._queue, (t + dl, self._seq, recv, payloads[slot[send]]))

    def deliver(self, t: float) -> dict[int, list]:
        """Pop every message due at or before t, grouped by receiver."""
        out: dict[int, list] = {}
        while self._queue and self._queue[0][0] <= t + 1e-9:
            _, _, recv, payload = heapq.heappop(self._queue)
            out.setdefault(recv, []).append(payload)
            self.delivered += 1
        return out
