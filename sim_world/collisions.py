"""Continuous collision checks over each physics step (pure functions + a monitor).

Between two samples every UAV moves on a straight segment, so the UAV-UAV closest
distance over the step is the minimum over s in [0, 1] of |d0 + s (d1 - d0)|, solved in
closed form: a crossing between samples is caught. UAV-box distance along a segment is a
convex function of s (distance to a convex set), minimised by golden-section search.
"""

from __future__ import annotations

import numpy as np


def segment_min_distance(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> np.ndarray:
    """Closest distance between two points moving linearly a0->a1 and b0->b1 over the
    same interval. Shapes (m, 3) -> (m,)."""
    d0 = a0 - b0
    dd = (a1 - b1) - d0
    den = np.einsum("ij,ij->i", dd, dd)
    s = np.where(den > 1e-18, -np.einsum("ij,ij->i", d0, dd) / np.maximum(den, 1e-18), 0.0)
    s = np.clip(s, 0.0, 1.0)
    return np.linalg.norm(d0 + s[:, None] * dd, axis=1)


def point_box_distance(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Euclidean distance from points (m, 3) to axis-aligned boxes (m, 3)/(m, 3); 0 inside."""
    d = np.maximum(np.maximum(lo - p, 0.0), p - hi)
    return np.linalg.norm(d, axis=-1)


def segment_box_min_distance(p0: np.ndarray, p1: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                             iters: int = 40) -> np.ndarray:
    """Minimum distance from segments p0->p1 to boxes, all (m, 3). Golden-section search
    on the convex distance function; exact to ~1e-8 of the segment length."""
    gr = (np.sqrt(5.0) - 1.0) / 2.0
    a = np.zeros(len(p0))
    b = np.ones(len(p0))
    seg = p1 - p0
    f = lambda s: point_box_distance(p0 + s[:, None] * seg, lo, hi)  # noqa: E731
    c = b - gr * (b - a)
    d = a + gr * (b - a)
    fc, fd = f(c), f(d)
    for _ in range(iters):
        left = fc < fd
        b = np.where(left, d, b)
        a = np.where(left, a, c)
        c_new = b - gr * (b - a)
        d_new = a + gr * (b - a)
        c, d = c_new, d_new
        fc, fd = f(c), f(d)
    return np.minimum.reduce([f(np.zeros(len(p0))), f(np.ones(len(p0))), fc, fd])


class CollisionMonitor:
    """Tracks, per UAV, the minimum separation, whether it collided, the deepest
    overlap and the first collision time, over every physics step."""

    def __init__(self, n: int, radius: float, tolerance: float, boxes: np.ndarray, ground_z: float | None = 0.0) -> None:
        self.n = n
        self.radius = radius
        self.collision_distance = 2.0 * radius
        self.tolerance = tolerance
        self.boxes = np.asarray(boxes, dtype=float).reshape(-1, 6)
        self.ground_z = ground_z
        self.min_sep = np.full(n, np.inf)
        self.min_obstacle = np.full(n, np.inf)
        self.collided = np.zeros(n, dtype=bool)
        self.overlap = np.zeros(n)
        self.first_t = np.full(n, np.nan)
        self.events: list[dict] = []

    def _hit(self, idx: np.ndarray, depth: np.ndarray, t: float, what: str, other) -> None:
        for k, i in enumerate(idx):
            self.overlap[i] = max(self.overlap[i], float(depth[k]))
            if not self.collided[i]:
                self.collided[i] = True
                self.first_t[i] = t
                if len(self.events) < 10000:
                    self.events.append({"t": round(t, 3), "uav": int(i), "with": what,
                                        "other": other if isinstance(other, str) else int(other[k]),
                                        "depth_m": round(float(depth[k]), 4)})

    def check(self, p0: np.ndarray, p1: np.ndarray, t: float) -> None:
        """Check the step p0 -> p1 (n, 3) that ended at time t."""
        step = float(np.max(np.linalg.norm(p1 - p0, axis=1))) if self.n else 0.0
        from scipy.spatial import cKDTree     # here: a command that only checks its options never loads scipy
        tree = cKDTree(p1)
        if self.n > 1:
            dist, _ = tree.query(p1, k=2)
            self.min_sep = np.minimum(self.min_sep, dist[:, 1])
            pairs = tree.query_pairs(self.collision_distance + 2 * step + 1e-6, output_type="ndarray")
            if len(pairs):
                i, j = pairs[:, 0], pairs[:, 1]
                d = segment_min_distance(p0[i], p1[i], p0[j], p1[j])
                np.minimum.at(self.min_sep, i, d)
                np.minimum.at(self.min_sep, j, d)
                hit = d < self.collision_distance - self.tolerance
                if hit.any():
                    depth = self.collision_distance - d[hit]
                    self._hit(i[hit], depth, t, "uav", j[hit])
                    self._hit(j[hit], depth, t, "uav", i[hit])
        if len(self.boxes):
            lo, hi = self.boxes[:, :3], self.boxes[:, 3:]
            centre = (lo + hi) / 2
            half = np.linalg.norm(hi - lo, axis=1) / 2
            near_u, near_b = [], []
            for b in range(len(self.boxes)):
                cand = tree.query_ball_point(centre[b], half[b] + self.radius + step + 1.0)
                near_u.extend(cand)
                near_b.extend([b] * len(cand))
            if near_u:
                u = np.asarray(near_u)
                bb = np.asarray(near_b)
                d = segment_box_min_distance(p0[u], p1[u], lo[bb], hi[bb])
                np.minimum.at(self.min_obstacle, u, d)
                hit = d < self.radius - self.tolerance
                if hit.any():
                    self._hit(u[hit], self.radius - d[hit], t, "obstacle", bb[hit])
        if self.ground_z is not None:
            low = np.minimum(p0[:, 2], p1[:, 2]) - self.ground_z
            self.min_obstacle = np.minimum(self.min_obstacle, np.maximum(low, 0.0))
            hit = np.nonzero(low < self.radius - self.tolerance)[0]
            if len(hit):
                self._hit(hit, self.radius - low[hit], t, "ground", "ground")
