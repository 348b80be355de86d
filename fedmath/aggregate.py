"""The maths of Algorithm 1 and equations 2, 4-6, as pure functions over arrays.

The regional-server loop only moves messages; everything that decides is here and is
tested with hand-computed values.
"""

from __future__ import annotations

import math

import numpy as np

from . import trim_kernel

AGGREGATIONS = ("trimmed-mean", "fedavg")
"""Algorithm 1's trimmed mean (the paper), or FedAvg's plain mean (the baseline)"""
SERVER_LR = 0.2
"""eta of Algorithm 1 (theta <- theta - eta * aggregate) by default: at 0.02 neither
learning nor the DP noise moves the federated head within a mission (hfgat bench privacy)"""


TRUST_RADIUS = 0.08
"""the trust region of Algorithm 1's server: the federated part stays within this L2
distance of the part it started from. Local DP at epsilon 1 moves the part about 1.3 in
a 30 s mission, as a random walk, while the honest signal moves it about 0.015
(docs/design-policy.md, "The drift is the privacy noise"); a walk is unbounded in time.
0.08 bounds the shift of the mean pair's danger logit at 0.5 in the worst direction, where
the fear sweep still kept success within 3 points"""


def trust_radius_for(aggregation: str, radius: float | None = None) -> float:
    """The trust radius a server gets: ``radius`` where one is named, otherwise TRUST_RADIUS
    with the trimmed mean (HF-GAT's server) and none with FedAvg (the paper's baseline is
    the plain mean)."""
    if radius is not None:
        return radius
    return TRUST_RADIUS if aggregation == "trimmed-mean" else 0.0


def project_to_ball(theta: np.ndarray, center: np.ndarray, radius: float) -> tuple[np.ndarray, bool]:
    """``theta`` moved onto the L2 ball of ``radius`` around ``center`` if it is outside
    (the nearest point of the ball), and whether it was."""
    d = theta - center
    n = float(np.linalg.norm(d))
    if n <= radius:
        return theta, False
    return center + d * (radius / n), True


def byzantine_bound(n: int) -> int:
    """The largest f with f < n / 3 (Algorithm 1: f = floor(n / 3) would allow n = 3f)."""
    return max(0, (n - 1) // 3)


#: from this many values (n * d) on, trimmed_mean(finite=True) uses the compiled kernel
COMPILED_FROM = 1 << 20


def trimmed_mean(grads: np.ndarray, f: int, chunk: int = 2048, finite: bool = False) -> np.ndarray:
    """Eq. 6: per coordinate, drop the f smallest and f largest values and average the
    rest. grads (n, d) -> (d,). Needs n > 2f.

    finite=True is the caller's word that every value is finite (Algorithm 1 checks
    each update on receipt); large inputs then go to the compiled sorting-network kernel
    (fedmath.trim_kernel) when numba is installed.

    Sorted in column blocks transposed to contiguous rows (cache-friendly; about 6x faster
    than np.partition along axis 0 for 50 x 100 000 float32 here); the middle of each
    sorted row is averaged by one matrix-vector product (a strided slice sum costs twice
    as much)."""
    g = np.asarray(grads)
    if g.dtype not in (np.float32, np.float64):
        g = g.astype(np.float64)
    n, d = g.shape
    if n <= 2 * f:
        raise ValueError(f"trimmed mean needs more than 2f = {2 * f} values (got {n})")
    if f == 0:
        return g.mean(axis=0)
    if finite and n * d >= COMPILED_FROM and trim_kernel.available():
        return trim_kernel.trimmed_mean_compiled(g, f)
    out = np.empty(d, dtype=g.dtype)
    w = np.zeros(n, dtype=g.dtype)
    w[f:n - f] = 1.0 / (n - 2 * f)
    for s in range(0, d, chunk):
        blk = np.ascontiguousarray(g[:, s:s + chunk].T)
        blk.sort(axis=1)
        np.matmul(blk, w, out=out[s:s + chunk])
    return out


def fedavg(grads: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Plain (weighted) mean: the FedAvg baseline, no filter."""
    g = np.asarray(grads)
    if weights is None:
        return g.mean(axis=0)
    w = np.asarray(weights, dtype=float)
    return (w[:, None] * g).sum(axis=0) / w.sum()


def staleness_weight(staleness: int, a: float = 0.5) -> float:
    """FedAsync polynomial staleness weight (1 + s)^-a; 1 for a fresh update."""
    if staleness < 0:
        raise ValueError(f"staleness must be >= 0 (got {staleness})")
    return (1.0 + staleness) ** (-a)


def _mad(x: np.ndarray) -> float:
    med = np.median(x)
    return float(1.4826 * np.median(np.abs(x - med)))


def _to_score(z: float, z_scale: float) -> float:
    """A robust z in [0, 1], so that z = z_scale lands on the paper's threshold 0.3."""
    return float(min(1.0, z * 0.3 / z_scale))


def anomaly_score(grad: np.ndarray, reference: np.ndarray, z_scale: float = 3.5) -> float:
    """A relative anomaly score in [0, 1] of one update against a reference set (the
    buffer or recent accepted updates), from robust z-scores of its log-norm and of its
    cosine to the reference's coordinate-wise median direction:

        z = max(|log|g| - med| / MAD, (med_cos - cos) / MAD_cos),  score = min(1, z / (z_scale / 0.3) )

    so a robust z of ``z_scale`` maps to the paper's threshold 0.3. With fewer than 3
    reference updates the score is 0 (nothing to compare with)."""
    ref = np.asarray(reference, dtype=np.float64)
    g = np.asarray(grad, dtype=np.float64)
    if ref.ndim != 2 or len(ref) < 3:
        return 0.0
    eps = 1e-12
    norms = np.log(np.linalg.norm(ref, axis=1) + eps)
    ln = math.log(np.linalg.norm(g) + eps)
    z_norm = abs(ln - np.median(norms)) / max(_mad(norms), 0.15)
    center = np.median(ref, axis=0)
    cn = np.linalg.norm(center)
    if cn < eps:
        z_dir = 0.0
    else:
        # each reference update against the median of the others (leave-one-out), as the
        # update judged is against the median of a set it is not in: against a median it
        # is part of, each of a few noise vectors has a cosine of 0.3-0.4 with it (6 of
        # them in 33 dimensions), and an honest newcomer's ~0 looked anomalous
        loo = leave_one_out_medians(ref)
        cos_ref = np.einsum("ij,ij->i", ref, loo) / (np.linalg.norm(ref, axis=1) * np.linalg.norm(loo, axis=1) + eps)
        cos_g = float(g @ center / (np.linalg.norm(g) * cn + eps))
        # the direction test only means something when the reference updates agree (under
        # heavy DP noise honest updates point anywhere; then the norm test carries)
        agree = np.median(cos_ref) >= 0.2
        z_dir = max(0.0, (np.median(cos_ref) - cos_g) / max(_mad(cos_ref), 0.05)) if agree else 0.0
    return _to_score(max(z_norm, z_dir), z_scale)


def leave_one_out_medians(x: np.ndarray) -> np.ndarray:
    """Row i: the coordinate-wise median of the rows of ``x`` (n >= 2) other than i, for
    all i in one sort (the median of n - 1 of the sorted column is one of its three middle
    values, or a mean of two of them, by the rank of the row left out)."""
    x = np.asarray(x, dtype=np.float64)
    n = len(x)
    if n < 2:
        raise ValueError("leave-one-out medians need at least 2 rows")
    order = np.argsort(x, axis=0, kind="stable")
    s = np.take_along_axis(x, order, axis=0)
    rank = np.empty_like(order)
    np.put_along_axis(rank, order, np.broadcast_to(np.arange(n)[:, None], x.shape), axis=0)
    h = n // 2
    if n % 2 == 0:          # n - 1 odd: the middle one of the rest
        return np.where(rank <= h - 1, s[h], s[h - 1])
    return np.where(rank < h, (s[h] + s[h + 1]) / 2,            # n - 1 even: the mean of the middle two
                    np.where(rank == h, (s[h - 1] + s[h + 1]) / 2, (s[h - 1] + s[h]) / 2))


def window_statistic(window) -> float:
    """log(|sum of a UAV's last m updates| / sqrt(m)): the persistence test's statistic."""
    w = np.asarray(window, dtype=np.float64)
    return math.log(float(np.linalg.norm(w.sum(axis=0))) / math.sqrt(len(w)) + 1e-12)


def excess_score(stat: float, reference_stats, z_scale: float = 3.5, mad_floor: float = 0.0,
                 scale: float | None = None) -> float:
    """One UAV's statistic against the other UAVs': a one-sided robust z (only "more than
    the others" counts) about their median, mapped to [0, 1] as anomaly_score; 0 with
    fewer than 3 others. The z's scale is the others' MAD (at least ``mad_floor``), or a
    known ``scale`` (colluders among the others widen their MAD, not a known scale)."""
    ref = np.asarray(reference_stats, dtype=np.float64)
    if len(ref) < 3:
        return 0.0
    s = scale if scale is not None else max(_mad(ref), mad_floor)
    return _to_score(max(0.0, stat - float(np.median(ref))) / s, z_scale)


def _cos(a: np.ndarray, b: np.ndarray) -> float:
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    return float(a @ b / (na * nb)) if na > 0 and nb > 0 else 0.0


def repeat_statistic(previous: np.ndarray, current: np.ndarray) -> float:
    """The cosine between a UAV's previous and current update: the repeat test's
    statistic."""
    return _cos(np.asarray(previous, dtype=np.float64), np.asarray(current, dtype=np.float64))


def repeat_score(stat: float, reference_stats, d: int, z_scale: float = 3.5) -> float:
    """The repeat test: repeat_statistic against the other UAVs' (excess_score, scale
    1/sqrt(d): the spread of the cosine of two independent noise vectors in d dimensions).
    Under local DP every honest release carries fresh Gaussian noise, so two consecutive
    releases of an honest UAV are nearly orthogonal (cosine about N(0, 1/d) when the noise
    dominates, as it does at epsilon <= 1). An update that repeats the previous one is
    not a fresh release: a replay, or ALIE, whose mu - z sigma of a sliding history moves
    by one sample a round (cosine near 0.9). Relative to the other UAVs, so that without
    DP noise, where honest updates are alike too, nothing stands out (their cosines sit
    near 1, so none can exceed the median by 3.5 / sqrt(d))."""
    return excess_score(stat, reference_stats, z_scale, scale=1.0 / math.sqrt(max(d, 1)))


def similarity_statistic(update: np.ndarray, others) -> float:
    """The largest cosine of an update with the latest updates of the other UAVs: the
    similarity test's statistic."""
    g = np.asarray(update, dtype=np.float64)
    ref = np.asarray(others, dtype=np.float64).reshape(-1, g.size)
    norms = np.linalg.norm(ref, axis=1) * np.linalg.norm(g)
    if not len(ref) or not norms.any():
        return 0.0
    return float(np.max(np.where(norms > 0, ref @ g / np.where(norms > 0, norms, 1.0), 0.0)))


def similarity_score(stat: float, reference_stats, d: int, m: int, z_scale: float = 3.5) -> float:
    """The similarity test: similarity_statistic against the other UAVs' (excess_score,
    scale 1.28 / sqrt(2 ln m d): the Gumbel spread of the largest of m cosines of
    independent noise vectors, slightly wide of the true one, so conservative).
    The same reasoning across UAVs (FoolsGold's, Fung et al. 2020): fresh noise makes two
    honest releases nearly orthogonal (in 33 dimensions the largest of 24 cosines is about
    0.35), while colluders pursuing one goal send alike updates; ALIE's share the
    direction -z sigma (cosines above 0.6 from their third update on)."""
    scale = 1.28 / math.sqrt(2.0 * math.log(max(m, 2)) * max(d, 1))
    return excess_score(stat, reference_stats, z_scale, scale=scale)


def drift_score(stat: float, reference_stats, z_scale: float = 3.5) -> float:
    """The persistence test: an anomaly score in [0, 1] of one UAV's window_statistic
    against the other UAVs' (robust z, one-sided).

    An honest update is a clipped gradient (|g| <= C) plus fresh Gaussian noise, so
    |sum of m| / sqrt(m) stays near sigma sqrt(d) whatever m is (the noise adds up like
    sqrt(m), a signal of norm <= C like m, and C is small against the noise). An attack
    can hide one update in the noise (ALIE puts mu - z sigma inside the spread of single
    honest updates), but to move the model it must push the same way round after round:
    a bias b per update adds m b to the sum and its statistic grows like sqrt(m) |b|,
    until it stands out. What passes is a persistent bias within the honest spread, which
    shrinks like 1 / sqrt(m). Same mapping to [0, 1] as anomaly_score."""
    return excess_score(stat, reference_stats, z_scale, mad_floor=0.15)


def sequence_loss(windows) -> float:
    """The share of messages lost, from each sender's recent sequence numbers (a window of
    the last ones received per sender, as RTP receivers count loss): per sender, the
    numbers its window spans that did not arrive over all it spans; the median over the
    senders, so that a minority sending made-up numbers (a jump of 10^9 would read as all
    lost) cannot raise it. Clock-free: a lockstep run whose simulated time runs slower than
    the wall clock, or a sender with nothing to send yet, loses nothing. 0 when nothing
    has arrived."""
    rates = []
    for w in windows:
        seqs = set(w)
        if seqs:
            rates.append(1.0 - len(seqs) / (max(seqs) - min(seqs) + 1))
    return float(np.median(rates)) if rates else 0.0


def threat_score(r_reject: float, d_anomaly: float, c_comm: float,
                 alpha: float = 0.5, beta: float = 0.3, gamma: float = 0.2) -> float:
    """Eq. 4: theta = alpha r_reject + beta d_anomaly + gamma c_comm, each in [0, 1]."""
    for name, v in (("r_reject", r_reject), ("d_anomaly", d_anomaly), ("c_comm", c_comm)):
        if not 0.0 <= v <= 1.0:
            raise ValueError(f"{name} must be in [0, 1] (got {v})")
    if min(alpha, beta, gamma) < 0 or abs(alpha + beta + gamma - 1.0) > 1e-9:
        raise ValueError("alpha, beta, gamma must be non-negative and sum to 1")
    return alpha * r_reject + beta * d_anomaly + gamma * c_comm


def epsilon_adaptive(theta: float, eps_min: float = 0.1, eps_max: float = 1.0) -> float:
    """Eq. 5: eps = eps_min + (1 - theta) (eps_max - eps_min)."""
    if not 0.0 <= theta <= 1.0:
        raise ValueError(f"theta must be in [0, 1] (got {theta})")
    return eps_min + (1.0 - theta) * (eps_max - eps_min)
