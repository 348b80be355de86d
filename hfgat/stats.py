"""Small statistics helpers for results."""

from __future__ import annotations

import math

import numpy as np


def percentiles(samples) -> dict:
    """``{p50, p95, p99, n}`` of a sample (None values when empty)."""
    a = np.asarray(list(samples), dtype=float)
    if a.size == 0:
        return {"p50": None, "p95": None, "p99": None, "n": 0}
    p50, p95, p99 = np.percentile(a, [50, 95, 99])
    return {"p50": round(float(p50), 4), "p95": round(float(p95), 4), "p99": round(float(p99), 4), "n": int(a.size)}


def mean_se(values) -> dict:
    """The mean and standard error (and count) of the values that are not None, to 4 places."""
    v = np.asarray([x for x in values if x is not None], dtype=float)
    if not len(v):
        return {"mean": None, "se": None, "n": 0}
    se = float(v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else None
    return {"mean": round(float(v.mean()), 4), "se": None if se is None else round(se, 4), "n": int(len(v))}
