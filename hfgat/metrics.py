"""Accuracy of risk predictions: AUC (Mann-Whitney, ties counted half) and precision and
recall at a threshold. Pure numpy."""

from __future__ import annotations

import numpy as np


def average_ranks(x: np.ndarray) -> np.ndarray:
    """1-based ranks of ``x``, ties sharing their average rank (scipy's ``rankdata``, which
    would cost the world a second to import)."""
    _, inv, counts = np.unique(x, return_inverse=True, return_counts=True)
    last = np.cumsum(counts)
    return ((last - counts + 1 + last) / 2.0)[inv.reshape(-1)]


def auc(labels: np.ndarray, scores: np.ndarray) -> float | None:
    labels = np.asarray(labels).astype(bool)
    scores = np.asarray(scores, dtype=float)
    pos, neg = labels.sum(), (~labels).sum()
    if pos == 0 or neg == 0:
        return None
    r = average_ranks(scores)
    return float((r[labels].sum() - pos * (pos + 1) / 2) / (pos * neg))


def balanced_accuracy(tp: int, fp: int, fn: int, tn: int) -> float | None:
    """The mean of the recalls of the classes that occur (scikit-learn's convention): with
    both classes (TPR + TNR) / 2; in a run without a single near miss, TNR alone, so a
    model that cries wolf still scores low; None without any label."""
    rates = [tp / (tp + fn)] if tp + fn else []
    rates += [tn / (tn + fp)] if tn + fp else []
    return sum(rates) / len(rates) if rates else None


def precision_recall(labels: np.ndarray, scores: np.ndarray, threshold: float) -> dict:
    labels = np.asarray(labels).astype(bool)
    pred = np.asarray(scores) > threshold
    tp = int((pred & labels).sum())
    fp = int((pred & ~labels).sum())
    fn = int((~pred & labels).sum())
    tn = int((~pred & ~labels).sum())
    return {"precision": tp / (tp + fp) if tp + fp else None, "recall": tp / (tp + fn) if tp + fn else None,
            # a missing class's 0/0 recall is left out, not counted as 0 (which would halve
            # the other class's)
            "balanced_accuracy": balanced_accuracy(tp, fp, fn, tn),
            "tp": tp, "fp": fp, "fn": fn, "tn": tn, "threshold": threshold}


# the layer-1 risk label: a neighbour comes within RISK_RADIUS_M within RISK_HORIZON_S
RISK_RADIUS_M = 3.0
RISK_HORIZON_S = 3.0
# the layer-2 conflict label: within REGIONAL_RADIUS_M within REGIONAL_HORIZON_S
REGIONAL_RADIUS_M = 10.0
REGIONAL_HORIZON_S = 10.0


def truth_labels(traj: np.ndarray, k: np.ndarray, i: np.ndarray, j: np.ndarray, horizon_ticks: int,
                 radius: float) -> np.ndarray:
    """Ground truth from the world's trajectory (K, n, 3) at decision ticks: 1 where UAVs
    i and j came within ``radius`` in ticks (k, k + horizon]."""
    K = len(traj)
    out = np.zeros(len(k), dtype=np.float32)
    steps = np.arange(1, horizon_ticks + 1)
    for s in range(0, len(k), 20000):
        kk, ii, jj = k[s:s + 20000], i[s:s + 20000], j[s:s + 20000]
        idx = np.minimum(kk[:, None] + steps[None, :], K - 1)
        d = np.linalg.norm(traj[idx, ii[:, None]] - traj[idx, jj[:, None]], axis=2)
        valid = (kk[:, None] + steps[None, :]) < K
        out[s:s + 20000] = np.any((d < radius) & valid, axis=1)
    return out


def mission_score(uavs: list[dict]) -> dict:
    """A mission's collision rate, success rate and mean time to goal (over the UAVs that
    reached it; None if none did), from the world's per-UAV results."""
    tg = [u["time_to_goal_s"] for u in uavs if u["time_to_goal_s"] is not None]
    return {"collision_rate": float(np.mean([u["collided"] for u in uavs])),
            "success_rate": float(np.mean([u["success"] for u in uavs])),
            "mean_time_to_goal_s": float(np.mean(tg)) if tg else None}


def collision_warnings(traj: np.ndarray, events: list[dict], dt: float, k_radio: int, radio_range_m: float,
                       k_sensor: int, sensor_range_m: float) -> list[dict]:
    """How long before each UAV-UAV collision the receiver could have known the UAV it hit.

    ``traj`` (K, n, 3): true positions at decision ticks ``dt`` apart; ``events``: the
    world's collision events (``uav``, ``other``, ``t``). The other UAV is within reach at a
    tick when it is among the receiver's ``k_radio`` nearest UAVs within ``radio_range_m``
    (the set the radio delivers) or its ``k_sensor`` nearest within ``sensor_range_m`` (the
    sensor's). ``warning_s`` is the unbroken run of such ticks that ends at the contact:
    with loss, latency and line of sight left out, the most warning any policy on that UAV
    had. Every UAV counts as a sender, a collided one too."""
    out = []
    K = len(traj)
    for e in events:
        if e.get("with") != "uav":
            continue
        a, b = int(e["uav"]), int(e["other"])
        c = min(int(e["t"] / dt + 1e-9), K - 1)
        start = c
        for k in range(c, -1, -1):
            d = np.linalg.norm(traj[k] - traj[k, a], axis=1)
            d[a] = np.inf
            rank = int((d < d[b]).sum())
            if not ((rank < k_radio and d[b] <= radio_range_m) or (rank < k_sensor and d[b] <= sensor_range_m)):
                break
            start = k
        rel_p = traj[start, b] - traj[start, a]
        nxt = min(start + 1, K - 1)
        rel_v = (traj[nxt, b] - traj[nxt, a] - rel_p) / dt if nxt > start else np.zeros(3)
        dist = float(np.linalg.norm(rel_p))
        out.append({"uav": a, "other": b, "t": float(e["t"]), "warning_s": round((c - start) * dt, 3),
                    "distance_at_warning_m": round(dist, 2),
                    "closing_m_s": round(float(-(rel_p @ rel_v) / max(dist, 1e-9)), 2)})
    return out


def dodge_time_s(separation_m: float, a_horizontal: float, decision_dt: float) -> float:
    """The least warning with which two UAVs on a collision course can still pass
    ``separation_m`` apart: each dodges sideways at the airframe's full horizontal
    acceleration from the next decision on (half the separation each), lag left out."""
    return decision_dt + float(np.sqrt(2.0 * (separation_m / 2.0) / a_horizontal))
