"""Temporal graph inputs of the learned layers, and self-labelling of past windows.

A :class:`TrackTable` keeps, per neighbour id, the last ``window`` ticks of what the UAV
knew of it (from its own sensor or from radio reports). :func:`window_features` turns
the tracks into, per neighbour and per tick of the window, the features of DESIGN.md:
relative position and velocity, distance, time and distance of closest approach, the
age of the information, its source (0 sensor, 1 radio) and a presence flag.

Shapes (N neighbours, T window ticks, F = N_FEATURES):
    feats  (N, T, F) float32, normalised
    mask   (N,) bool, True where the neighbour is real (rows are padded to a batch)
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

POS_WEIGHT = 61.0
"""the positives' weight in the local loss by default: (1 - p) / p for the near-miss
rate p = 1.6 % of the shipped head's training data. It balances the classes, so that
learning moves the balanced accuracy (with plain BCE, for which the head was trained,
learning cannot raise it and only the noise moves it: hfgat bench privacy). The loss's
optimum puts the balanced decision (near-miss probability pi >= p) at 0.5; at 0.8, where
the risk is used and scored, it decides for pi >= about 4p. 4 (1 - p) / p would put it
at 0.8 (bench privacy --objective balanced-at-0.8)."""
EXPERIENCE = 256
"""self-labelled windows a UAV keeps by default, a uniform sample of its mission's"""
N_FEATURES = 12
N_OWN = 6
POS_SCALE = 100.0
VEL_SCALE = 20.0
T_SCALE = 10.0
AGE_SCALE = 2.0


def closest_approach(rel_p: np.ndarray, rel_v: np.ndarray, horizon: float = T_SCALE) -> tuple[np.ndarray, np.ndarray]:
    """Time (clipped to [0, horizon]) and distance of closest approach of relative motion
    rel_p + rel_v t. Shapes (..., 3) -> (...), (...)."""
    vv = np.sum(rel_v * rel_v, axis=-1)
    t = np.where(vv > 1e-9, -np.sum(rel_p * rel_v, axis=-1) / np.maximum(vv, 1e-9), 0.0)
    t = np.clip(t, 0.0, horizon)
    d = np.linalg.norm(rel_p + rel_v * t[..., None], axis=-1)
    return t, d


def pair_features(own_p, own_v, p, v, age, source) -> np.ndarray:
    """Features of neighbours at one tick. own_p/own_v (..., 3) broadcast against p/v (..., 3)."""
    rel_p = p - own_p
    rel_v = v - own_v
    tc, dc = closest_approach(rel_p, rel_v)
    dist = np.linalg.norm(rel_p, axis=-1)
    return np.concatenate([
        rel_p / POS_SCALE, rel_v / VEL_SCALE, (dist / POS_SCALE)[..., None], (tc / T_SCALE)[..., None],
        (dc / POS_SCALE)[..., None], (np.asarray(age) / AGE_SCALE)[..., None] * np.ones_like(dist)[..., None],
        np.asarray(source, dtype=float)[..., None] * np.ones_like(dist)[..., None], np.ones_like(dist)[..., None],
    ], axis=-1).astype(np.float32)


def own_features(vel: np.ndarray, goal_dir: np.ndarray) -> np.ndarray:
    """The UAV's own state h_i input: velocity and unit direction to its goal."""
    return np.concatenate([vel / VEL_SCALE, goal_dir]).astype(np.float32)


@dataclass
class Sample:
    """One neighbour's latest known state."""
    t: float
    pos: np.ndarray
    vel: np.ndarray
    source: int  # 0 sensor, 1 radio


@dataclass
class TrackTable:
    """Per neighbour id: the state known at each of the last ``window`` decision ticks
    (rows [t_sample, pos, vel, source]); the UAV's own state per tick beside them. Every
    track gets a row every tick (the last known state is carried while it is younger
    than ``max_age``), so row k from the end of a track lines up with row k from the end
    of the own history.

    The rows live in one ring buffer, (slots, window, 8), whose write column every track
    shares: a tick's update and the window of any set of neighbours are a few array
    operations, not a Python loop over per-neighbour queues."""

    window: int = 8
    max_age: float = 2.0

    def __post_init__(self) -> None:
        T = self.window
        self._slot: dict[int, int] = {}
        """neighbour id -> its row of the buffer, in the order the tracks began"""
        self._free: list[int] = list(range(15, -1, -1))
        self._rows = np.zeros((16, T, 8))
        self._len = np.zeros(16, dtype=np.int64)
        """rows each slot's track has, at most ``window``"""
        self._own = np.zeros((T, 7))
        self._own_len = 0
        self._col = -1
        """the column written last (tick count modulo ``window``)"""

    def __len__(self) -> int:
        return len(self._slot)

    def _alloc(self) -> int:
        if not self._free:
            n = len(self._rows)
            m = 2 * n
            self._rows = np.concatenate([self._rows, np.zeros((m - n, self.window, 8))])
            self._len = np.concatenate([self._len, np.zeros(m - n, dtype=np.int64)])
            self._free = list(range(m - 1, n - 1, -1))
        s = self._free.pop()
        self._len[s] = 0
        return s

    def update(self, t: float, own_p: np.ndarray, own_v: np.ndarray, sensed: dict[int, Sample], radio: dict[int, Sample]) -> None:
        """Record this tick. A sensor detection wins over a radio report of the same id;
        a radio report carries its own timestamp (its age grows with latency)."""
        latest = dict(radio)
        latest.update(sensed)
        rows = np.array([[s.t, *s.pos, *s.vel, s.source] for s in latest.values()], dtype=float).reshape(-1, 8)
        self.update_rows(t, own_p, own_v, list(latest), rows)

    def update_rows(self, t: float, own_p: np.ndarray, own_v: np.ndarray, ids: list[int], rows: np.ndarray) -> None:
        """``update`` with this tick's states already merged: distinct ``ids`` (new tracks
        begin in their order) and their rows (k, 8) [t_sample, pos, vel, source]."""
        T = self.window
        prev, col = self._col, (self._col + 1) % T
        self._col = col
        self._own[col] = np.array([t, *own_p, *own_v])
        self._own_len = min(self._own_len + 1, T)
        if ids:
            for j in ids:
                if j not in self._slot:
                    self._slot[j] = self._alloc()
            got = np.array([self._slot[j] for j in ids])
            self._rows[got, col] = rows
            self._len[got] = np.minimum(self._len[got] + 1, T)
        latest = set(ids)
        others = [j for j in self._slot if j not in latest]
        if others:
            so = np.array([self._slot[j] for j in others])
            stale = t - self._rows[so, prev, 0] > self.max_age
            for j, s in zip(np.asarray(others)[stale].tolist(), so[stale].tolist()):
                del self._slot[j]
                self._free.append(s)
            keep = so[~stale]
            self._rows[keep, col] = self._rows[keep, prev]
            self._len[keep] = np.minimum(self._len[keep] + 1, T)

    def current(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """ids (k,), positions extrapolated to t (k, 3), velocities (k, 3), sources (k,)."""
        k = len(self._slot)
        ids = np.fromiter(self._slot.keys(), dtype=np.int64, count=k)
        if not k:
            z = np.zeros((0, 3))
            return ids, z, z, np.zeros(0)
        last = self._rows[np.fromiter(self._slot.values(), dtype=np.int64, count=k), self._col]
        pos = last[:, 1:4] + last[:, 4:7] * (t - last[:, 0:1])
        return ids, pos, last[:, 4:7], last[:, 7]

    def features(self, ids: np.ndarray) -> np.ndarray:
        """(len(ids), window, N_FEATURES) for the given neighbour ids, newest tick last;
        ticks before a track began are zero (presence flag 0)."""
        T = self.window
        n = len(ids)
        if n == 0:
            return np.zeros((0, T, N_FEATURES), dtype=np.float32)
        order = (np.arange(1, T + 1) + self._col) % T                 # the columns, oldest first
        own = self._own[order]
        own[:T - self._own_len] = 0.0
        sl = np.array([self._slot.get(j, -1) for j in ids.tolist()])
        known = sl >= 0
        slot = np.where(known, sl, 0)                                 # unknown ids read slot 0, then masked
        rows = self._rows[slot][:, order]
        span = np.where(known, np.minimum(self._len[slot], self._own_len), 0)
        present = np.arange(T)[None, :] >= (T - span)[:, None]
        rows[~present] = 0.0
        age = own[None, :, 0] - rows[:, :, 0]
        p = rows[:, :, 1:4] + rows[:, :, 4:7] * age[..., None]
        out = pair_features(own[None, :, 1:4], own[None, :, 4:7], p, rows[:, :, 4:7], age, rows[:, :, 7])
        out[~present] = 0.0
        return out


@dataclass
class SelfLabeler:
    """Labels a UAV's own past windows from what it later observed: did that neighbour
    come within ``radius`` within ``horizon`` seconds? With ``soft``, the label is instead
    the separation penalty relu(1 - d / soft)^2 of the closest distance d observed (the
    policy head's danger target). (Training data for local and federated learning.)"""

    radius: float = 3.0
    horizon: float = 3.0
    soft: float | None = None
    pending: deque = field(default_factory=deque)
    observed: dict[int, deque] = field(default_factory=dict)

    def add(self, t: float, ids: np.ndarray, feats: np.ndarray, own: np.ndarray) -> None:
        self.pending.append((t, ids.copy(), feats, own))

    def observe(self, t: float, ids: np.ndarray, dist: np.ndarray) -> None:
        for j, d in zip(ids.tolist(), dist.tolist()):
            self.observed.setdefault(j, deque(maxlen=200)).append((t, d))

    def ready(self, t: float) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Windows whose horizon has passed: (feats, own, labels) each."""
        out = []
        while self.pending and self.pending[0][0] + self.horizon <= t + 1e-9:
            t0, ids, feats, own = self.pending.popleft()
            labels = np.zeros(len(ids), dtype=np.float32)
            for r, j in enumerate(ids.tolist()):
                seen = [d for (tt, d) in self.observed.get(j, ()) if t0 < tt <= t0 + self.horizon + 1e-9]
                if not seen:
                    continue
                d = min(seen)
                labels[r] = max(0.0, 1.0 - d / self.soft) ** 2 if self.soft else float(d < self.radius)
            out.append((feats, own, labels))
        return out
