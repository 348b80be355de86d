"""Algorithm 1 of the paper, without transport: the asynchronous Byzantine-robust
buffer of one regional server.

- An update is a delta against a model version; an unknown (future or too old) version
  is rejected, a stale one is weighted down (FedAsync polynomial weight).
- Each update gets a relative anomaly score in [0, 1] against the latest submissions of
  the other UAVs of the region (robust statistics: median and MAD, so a Byzantine
  minority cannot define "normal"; scoring only against accepted updates would let the
  first few, possibly Byzantine, arrivals set the reference). Below tau_anomaly (0.3) it
  enters the buffer, else it is rejected and counted against its sender (the threat
  score's rejection rate). Until three other UAVs have submitted, updates wait.
- The persistence test (aggregate.drift_score): once a UAV has sent ``drift_min``
  updates, the sum of its last (up to ``drift_window``) ones is scored against the
  other UAVs' (normalised by sqrt(m)).
  Under local DP a stealthy attack (ALIE) hides each update in the honest noise, but
  its bias repeats every round and does not average away like the noise does.
- The fresh-noise tests: the cosine of a UAV's update with its previous one
  (aggregate.repeat_score), and its largest cosine with the other UAVs' latest updates
  (aggregate.similarity_score), each against the other UAVs' values. An honest release
  carries fresh DP noise, so two of them, the same UAV's or two UAVs', are nearly
  orthogonal; a replay, ALIE (a statistic of a sliding history, shared in direction by
  the colluders) or any colluders pursuing one goal are not.
- Norms are judged in units of each release's noise: an update comes with the noise
  std of its DP release (from its epsilon, which the server checks against the region's
  privacy policy), and the norm tests (anomaly and persistence) see delta / sigma. The
  release epsilon follows the threat score the UAV last heard, so two honest UAVs may
  release a few seconds apart at epsilons 0.6 apart: raw norms that differ by the noise
  ratio (1.6x at 1.0 vs 0.6), which the norm test alone took for an attack.
- At most one update per UAV per buffer, so that f < n/3 holds inside each buffer even
  if a Byzantine sender floods.
- When the buffer holds at least 2f + 1 updates (f = the Byzantine bound of the region),
  theta <- theta - eta * TrimmedMean(buffer, f) (eq. 2 and 6), the version increments
  and the buffer clears; the caller broadcasts the new model.
- Trust region (``trust_radius`` > 0, an addition to the paper): after each step theta
  is moved back onto the ball of that radius around ``anchor`` (the part the server
  started from) if it left it, and so is an adopted global model. The DP noise of local
  releases makes theta a random walk that no aggregation averages away within a mission
  (fedmath.aggregate.TRUST_RADIUS); the ball bounds what it, or any update that gets
  through, can do to the decisions, for a mission of any length.
- Quarantine (on evidence: a UAV rejected as hostile 5 times) counts against f: a
  quarantined UAV is taken as one of the f Byzantine ones, so at most f_active = f - q
  are among the others. Its updates leave the buffer and the reference sets (a scaled
  update kept as "latest" widened every later norm test), and the quorum becomes
  max(2 f_active + 1, min(2f + 1, active - f_active)), active = the members not
  quarantined that sent an update within the last 3n submissions: a buffer the honest
  active UAVs can fill by themselves, still holding more than twice the Byzantine ones
  that may be left. The trim is min(f, (m - 1) / 2) of m buffered, at least f_active.
  Without it a region given more Byzantine UAVs than f (15 of 50 placed at random put 11
  in one region of 25, f = 8) stalled for good once they were rejected: 14 honest UAVs
  cannot fill a quorum of 17.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from fedmath.aggregate import (anomaly_score, byzantine_bound, drift_score, fedavg, project_to_ball, repeat_score,
                        repeat_statistic, similarity_score, similarity_statistic, staleness_weight, trimmed_mean,
                        window_statistic)


NO_FRESH_NOISE = "no fresh noise"
"""rejected_why kind of the fresh-noise tests' rejections"""
PERSISTENT_BIAS = "persistent bias"
"""rejected_why kind of the persistence test's rejections"""


@dataclass
class Verdict:
    accepted: bool
    reason: str
    score: float = 0.0
    aggregated: bool = False


@dataclass
class RegionalAggregator:
    theta: np.ndarray
    region_size: int
    """UAVs of the region (sets f)"""
    eta: float = 1.0
    tau_anomaly: float = 0.3
    max_staleness: int = 5
    aggregation: str = "trimmed-mean"
    """"trimmed-mean" (the paper) or "fedavg" (baseline: plain mean, no filter)"""
    f_override: int | None = None
    version: int = 0
    buffer: dict = field(default_factory=dict)
    latest: dict = field(default_factory=dict)
    latest_unit: dict = field(default_factory=dict)
    """per UAV, its latest update in units of its release's noise std (the norm tests')"""
    pending: list = field(default_factory=list)
    min_reference: int | None = None
    """latest updates of other UAVs an update is scored against before it is judged
    (default 2f: with f Byzantine among them the honest ones are the majority, so the
    robust reference is honest)"""
    drift_window: int = 16
    """updates per UAV the persistence test looks back on (0: no persistence test)"""
    drift_min: int = 4
    """updates a UAV must have sent before the persistence test judges it"""
    sent: dict = field(default_factory=dict)
    """per UAV, its last drift_window updates (all it sent, accepted or not)"""
    drift_stats: dict = field(default_factory=dict)
    """per UAV with at least drift_min of them, window_statistic of those updates
    (computed once per update, not once per judge)"""
    repeat_test: bool = True
    """the fresh-noise tests: judge each update's cosine with the sender's previous one
    (repeat) and with the other UAVs' latest (similarity)"""
    repeat_stats: dict = field(default_factory=dict)
    """per UAV, repeat_statistic of its last two updates"""
    similarity_stats: dict = field(default_factory=dict)
    """per UAV, similarity_statistic of its latest update (when it arrived)"""
    accepted: dict = field(default_factory=dict)
    rejected: dict = field(default_factory=dict)
    rejected_why: dict = field(default_factory=dict)
    """per UAV, its rejections counted by kind"""
    suspicious: dict = field(default_factory=dict)
    """rejections that are evidence against the sender (anomalous, persistent bias,
    malformed), not those a late honest update also gets (an old model version)"""
    history: list = field(default_factory=list)
    quarantined: set = field(default_factory=set)
    """quarantined UAVs (by the ledger's order, or by the server itself in a run without
    ledger peers; add them with quarantine()): their updates are refused"""
    submissions: int = 0
    last_sent: dict = field(default_factory=dict)
    """per UAV, the submission count when it last sent (who is active)"""
    trust_radius: float = 0.0
    """the trust region's radius around ``anchor`` (0: none)"""
    anchor: np.ndarray | None = None
    """the trust region's centre (None: theta as the aggregator was made)"""
    bounded: int = 0
    """versions (and adopted models) moved back onto the trust region's boundary"""

    def __post_init__(self) -> None:
        if self.anchor is None:
            self.anchor = np.array(self.theta, dtype=np.float64, copy=True)

    def within_trust(self, theta: np.ndarray) -> tuple[np.ndarray, bool]:
        """``theta`` moved onto the trust region if it is outside, and whether it was."""
        theta = np.asarray(theta, dtype=np.float64)
        if self.trust_radius <= 0:
            return theta, False
        return project_to_ball(theta, self.anchor, self.trust_radius)

    def _set(self, theta: np.ndarray) -> None:
        """The next version's theta, within the trust region (counted when bounded)."""
        self.theta, moved = self.within_trust(theta)
        self.bounded += int(moved)
        self.version += 1
        self.buffer = {}

    def adopt(self, theta: np.ndarray) -> None:
        """Take a global model as the next version (within the trust region)."""
        self._set(theta)

    @property
    def f(self) -> int:
        return self.f_override if self.f_override is not None else byzantine_bound(self.region_size)

    @property
    def f_active(self) -> int:
        """The Byzantine bound among the UAVs not quarantined (each quarantined one is
        taken as one of the f)."""
        return max(self.f - len(self.quarantined), 0)

    def active(self) -> int:
        """Members not quarantined that sent an update within the last 3n submissions."""
        horizon = self.submissions - 3 * max(self.region_size, 1)
        return sum(1 for u, at in self.last_sent.items() if at > horizon and u not in self.quarantined)

    @property
    def quorum(self) -> int:
        fa = self.f_active
        if fa == self.f:
            return 2 * self.f + 1
        return max(2 * fa + 1, min(2 * self.f + 1, self.active() - fa))

    def _need(self) -> int:
        """Other UAVs' statistics a judgement waits for: 2 f_active (at least 3), so that
        the honest ones are not outnumbered in the reference."""
        return max(3, 2 * self.f_active)

    def quarantine(self, uav: int) -> None:
        """Refuse ``uav``'s updates from now on, and drop what it sent from the buffer and
        from the references the others are judged against (the version moves on if the
        buffer now meets the quorum)."""
        self.quarantined.add(uav)
        for d in (self.buffer, self.latest, self.latest_unit, self.sent, self.drift_stats, self.repeat_stats,
                  self.similarity_stats):
            d.pop(uav, None)
        self.pending = [p for p in self.pending if p[0] != uav]
        if self.buffer and len(self.buffer) >= self.quorum:
            self._aggregate()      # the smaller quorum may be met already (each honest UAV waits in it)

    def rejected_as(self, kind: str) -> dict:
        """Per UAV, its rejections of one kind (a key of ``rejected_why``)."""
        return {u: w[kind] for u, w in self.rejected_why.items() if kind in w}

    @property
    def rejected_repeat(self) -> dict:
        """Of the rejections, those by the fresh-noise tests (repeat or similarity)."""
        return self.rejected_as(NO_FRESH_NOISE)

    @property
    def rejected_persistent(self) -> dict:
        """Of the rejections, those by the persistence test."""
        return self.rejected_as(PERSISTENT_BIAS)

    def rejection_rate(self) -> float:
        a, r = sum(self.accepted.values()), sum(self.rejected.values())
        return r / (a + r) if a + r else 0.0

    def reject(self, uav: int, reason: str, score: float = 1.0, evidence: bool = True, kind: str | None = None) -> Verdict:
        """Count a rejection against ``uav`` (``evidence``: one that counts towards
        quarantine), under ``kind`` (default: the reason) in ``rejected_why``."""
        self.rejected[uav] = self.rejected.get(uav, 0) + 1
        why = self.rejected_why.setdefault(uav, {})
        why[kind or reason] = why.get(kind or reason, 0) + 1
        if evidence:
            self.suspicious[uav] = self.suspicious.get(uav, 0) + 1
        return Verdict(False, reason, score)

    def submit(self, uav: int, base_version: int, delta: np.ndarray, noise_sigma: float = 0.0) -> Verdict:
        """Judge one update. ``noise_sigma``: the std of the DP noise it was released with
        (0: none); its norm is judged as |delta| / sigma."""
        if uav in self.quarantined:
            return self.reject(uav, "quarantined", evidence=False)
        delta = np.asarray(delta, dtype=np.float64)
        if delta.shape != self.theta.shape or not np.isfinite(delta).all():
            return self.reject(uav, f"expected {self.theta.shape[0]} finite values", kind="malformed")
        staleness = self.version - base_version
        if staleness < 0 or staleness > self.max_staleness:
            return self.reject(uav, f"unknown model version {base_version} (current {self.version})", evidence=False,
                               kind="unknown version")
        if uav in self.buffer or any(p[0] == uav for p in self.pending):
            return Verdict(False, "one update per UAV per aggregation", 0.0)
        self.submissions += 1
        self.last_sent[uav] = self.submissions
        if self.repeat_test:
            if uav in self.latest:
                self.repeat_stats[uav] = repeat_statistic(self.latest[uav], delta)
            others = [v for k, v in self.latest.items() if k != uav]
            if others:
                self.similarity_stats[uav] = similarity_statistic(delta, others)
        self.latest[uav] = delta
        unit = delta / noise_sigma if noise_sigma > 0 else delta
        self.latest_unit[uav] = unit
        if self.drift_window:
            window = self.sent.setdefault(uav, deque(maxlen=self.drift_window))
            window.append(unit)
            if len(window) >= self.drift_min:
                self.drift_stats[uav] = window_statistic(window)
        if self.aggregation == "fedavg":
            return self._admit(uav, delta, staleness, 0.0)
        self.pending.append((uav, delta, unit, staleness))
        verdict = Verdict(True, "waiting for reference updates", 0.0)
        ready, self.pending = self.pending, []
        for u, d, du, s in ready:
            others = [v for k, v in self.latest_unit.items() if k != u]
            need = self._need() if self.min_reference is None else self.min_reference
            if len(others) < need:
                self.pending.append((u, d, du, s))
                continue
            score = anomaly_score(du, np.stack(others)) if others else 0.0
            persistent = self._drift(u)
            repeated = self._fresh_noise(u)
            if score >= self.tau_anomaly:
                v = self.reject(u, "anomalous", score)
            elif repeated >= self.tau_anomaly:
                v = self.reject(u, "no fresh noise (repeats an update)", repeated, kind=NO_FRESH_NOISE)
            elif persistent >= self.tau_anomaly:
                v = self.reject(u, PERSISTENT_BIAS, persistent)
            else:
                v = self._admit(u, d, s, score)
            if u == uav:
                verdict = v
            elif v.aggregated:
                verdict.aggregated = True
        return verdict

    def _fresh_noise(self, uav: int) -> float:
        """The fresh-noise score of ``uav``'s latest update: the larger of the repeat and
        similarity scores (each 0 until enough other UAVs have their statistic)."""
        need = self._need()
        d = self.theta.shape[0]
        score = 0.0
        mine, others = self.repeat_stats.get(uav), [v for k, v in self.repeat_stats.items() if k != uav]
        if mine is not None and len(others) >= need:
            score = repeat_score(mine, others, d)
        mine, others = self.similarity_stats.get(uav), [v for k, v in self.similarity_stats.items() if k != uav]
        if mine is not None and len(others) >= need:
            score = max(score, similarity_score(mine, others, d, max(len(self.latest) - 1, 2)))
        return score

    def _drift(self, uav: int) -> float:
        """The persistence score of ``uav`` (0 until it and enough others have full windows)."""
        mine = self.drift_stats.get(uav)
        others = [v for k, v in self.drift_stats.items() if k != uav]
        if mine is None or len(others) < self._need():
            return 0.0
        return drift_score(mine, others)

    def _admit(self, uav: int, delta: np.ndarray, staleness: int, score: float) -> Verdict:
        self.accepted[uav] = self.accepted.get(uav, 0) + 1
        self.buffer[uav] = (delta, staleness_weight(staleness))
        if len(self.buffer) >= self.quorum:
            self._aggregate()
            return Verdict(True, "accepted", score, aggregated=True)
        return Verdict(True, "accepted", score)

    def _aggregate(self) -> None:
        deltas = np.stack([d * w for d, w in self.buffer.values()])
        if self.aggregation == "fedavg":
            agg = fedavg(deltas)
        else:
            # f per side, or as many as the buffer allows (at least f_active: see quorum)
            agg = trimmed_mean(deltas, min(self.f, (len(deltas) - 1) // 2), finite=True)
        n = len(self.buffer)
        self._set(self.theta - self.eta * agg)
        self.history.append({"version": self.version, "n": n, "norm": float(np.linalg.norm(agg)),
                             "from_anchor": float(np.linalg.norm(self.theta - self.anchor))})
