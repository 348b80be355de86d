"""The UAV side of layer-2 learning: local training of the federated part (the final
layer of the layer-1 risk head) on the UAV's own self-labelled experience, clipping,
Gaussian noise at epsilon_adaptive (eq. 5) from its region's threat score, an RDP
accountant with an optional total budget, asynchronous sends, model broadcasts applied;
and, for a Byzantine UAV, its attack.

Only the last linear layer (hidden + 1 parameters) is federated: local DP at epsilon <= 1
drowns a large gradient in noise, a small one can still be learned (DESIGN.md).

The clipping norm is 0.1: the DP noise scales with it, so it should sit near the norms
honest updates have. Measured on crossing missions with the shipped model (160 local
batches of 32 windows): median 0.02, 90th percentile 0.15, 99th 0.36. At the earlier
1.0 the noise was 50x the median update; 0.1 keeps most updates unclipped, clips the
rare large ones (batches holding near misses) and cuts the noise tenfold.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import torch

from hfgat import wire
from hfgat.metrics import RISK_HORIZON_S, RISK_RADIUS_M
from fedmath.aggregate import byzantine_bound, epsilon_adaptive
from fedmath.privacy import (RELEASE_CLIP, RELEASE_DELTA, Accountant, clip as clip_norm, gaussian_sigma, parse_dp,
                                     privatize_update)

from . import attacks
from .features import SelfLabeler
from .policy import DANGER_SEP_M, HORIZON_S


BATCH = 32
"""self-labelled windows per local gradient"""
def _load_malloc_trim():
    try:
        import ctypes

        return ctypes.CDLL(None).malloc_trim
    except (OSError, AttributeError):  # not glibc
        return None


_MALLOC_TRIM = _load_malloc_trim()


def _trim_heap() -> None:
    """Give the batch's freed memory back to the OS (glibc keeps it otherwise, and each
    UAV process's PSS would creep up by ~10 MB over a mission)."""
    if _MALLOC_TRIM is not None:
        _MALLOC_TRIM(0)


def head_gradient(z: np.ndarray, logit: np.ndarray, y: np.ndarray, pos_weight: float = 1.0) -> np.ndarray:
    """The gradient of the mean BCE w.r.t. the last linear layer (w, b), in closed form,
    from its inputs z (m, h), its logits (m,) and the labels (m,):
    d/dw = mean (sigmoid(w z + b) - y) z, d/db = mean (sigmoid(w z + b) - y).
    ``pos_weight``: the positives' weight in the loss, as in torch's BCEWithLogitsLoss
    (their error term is multiplied by it); 1 is plain BCE."""
    z = np.asarray(z, dtype=np.float64)
    logit = np.clip(np.asarray(logit, dtype=np.float64), -60.0, 60.0)     # sigmoid is 0 or 1 there anyway
    y = np.asarray(y, dtype=np.float64)
    err = 1.0 / (1.0 + np.exp(-logit)) - y
    if pos_weight != 1.0:
        err = err * np.where(y > 0.5, pos_weight, 1.0)
    return np.concatenate([(err[:, None] * z).mean(axis=0), [err.mean()]])


class FederatedClient:
    def __init__(self, model, uav: int, region: int, region_size: int, rng: np.random.Generator,
                 dp: str = "adaptive", budget: float | None = None, attack: str | None = None,
                 n_byzantine_region: int = 0, clip: float = RELEASE_CLIP, delta: float = RELEASE_DELTA,
                 period_s: float = 2.0, pos_weight: float = 1.0, experience: int = 0) -> None:
        self.model, self.uav, self.region = model, uav, region
        self.region_size = region_size
        self.rng = rng
        self.dp_mode, self.dp_eps = parse_dp(dp)
        self.acct = Accountant(delta=delta, budget=budget)
        self.attack = attack
        self.n_byz = n_byzantine_region
        self.clip, self.delta, self.period = clip, delta, period_s
        self.pos_weight = pos_weight
        self.pairs = model.policy is not None
        """with a policy head the federated part is its danger network's last layer, and the
        experience is the danger network's hidden layer for each neighbour under the
        velocity the UAV flew (issue 21); otherwise the layer-1 risk head's last layer on
        the neighbours' windows"""
        self.head = model.policy.danger[-1] if self.pairs else model.local.head[-1]
        self.version = 0
        self.threat = 0.0
        # the policy head's danger is a soft separation penalty over its own horizon
        self.labeler = (SelfLabeler(horizon=HORIZON_S, soft=DANGER_SEP_M) if self.pairs
                        else SelfLabeler(radius=RISK_RADIUS_M, horizon=RISK_HORIZON_S))
        self.experience = experience
        self.data: deque | list = deque(maxlen=BATCH) if experience == 0 else []
        """the UAV's self-labelled windows: the last BATCH, or (``experience`` > 0) a
        uniform sample of all the mission's so far, ``experience`` at most (Algorithm R)"""
        self.seen = 0
        """self-labelled windows so far"""
        self.history: deque = deque(maxlen=10)
        self.last_send = 0.0
        self.sent = 0
        self.refused = 0
        self.suspects: set[int] = set()

    # ------------------------------------------------------------ parameters
    def params(self) -> np.ndarray:
        return torch.cat([self.head.weight.detach().ravel(), self.head.bias.detach().ravel()]).numpy().astype(np.float64)

    def set_params(self, theta: np.ndarray) -> None:
        w = self.head.weight
        with torch.no_grad():
            w.copy_(torch.from_numpy(np.array(theta[: w.numel()], dtype=np.float32)).reshape(w.shape))
            self.head.bias.copy_(torch.from_numpy(np.array(theta[w.numel():], dtype=np.float32)))

    def on_model(self, m: wire.ModelUpdate) -> bool:
        """Take a newer model of this UAV's region; False for one that cannot be the
        region's (another region, another shape, or a version further ahead than
        MAX_VERSION_AHEAD), which the caller counts. An older version is ignored."""
        if m.region != self.region or m.theta.size != self.params().size or m.version > self.version + wire.MAX_VERSION_AHEAD:
            return False
        if m.version >= self.version:
            self.set_params(m.theta)
            self.version = m.version
        return True

    def on_threat(self, t: wire.Threat) -> bool:
        """Hear this region's threat score; False for another region's (the caller counts it)."""
        if t.region != self.region:
            return False
        self.threat = t.theta
        return True

    # ------------------------------------------------------------ experience
    def record(self, t: float, ids: np.ndarray, feats: np.ndarray, own: np.ndarray, all_ids: np.ndarray,
               all_dist: np.ndarray) -> None:
        if len(ids):
            self.labeler.add(t, ids, feats, own)
        self.labeler.observe(t, all_ids, all_dist)
        for row in self.labeler.ready(t):
            self.seen += 1
            if self.experience == 0 or len(self.data) < self.experience:
                self.data.append(row)
            else:
                j = int(self.rng.integers(self.seen))
                if j < self.experience:
                    self.data[j] = row

    def _batch(self) -> list:
        """The windows of one local step: all the recent ones, or BATCH drawn from the
        reservoir (windows from the whole mission: consecutive windows repeat the same
        encounters, a sample of the mission's does not)."""
        if self.experience == 0 or len(self.data) <= BATCH:
            return list(self.data)
        return [self.data[i] for i in self.rng.choice(len(self.data), size=BATCH, replace=False)]

    def _gradient(self, flip: bool = False) -> np.ndarray:
        rows = self._batch()
        if self.pairs:
            z = np.concatenate([r[0] for r in rows]).astype(np.float32)
            y = np.concatenate([attacks.flip_labels(r[2]) if flip else r[2] for r in rows])
            w, b = self.head.weight.detach().numpy()[0], float(self.head.bias.detach()[0])
            return head_gradient(z, z @ w + b, y, self.pos_weight)
        N = max(len(r[0]) for r in rows)
        T, F = rows[0][0].shape[1:]
        feats = np.zeros((len(rows), N, T, F), dtype=np.float32)
        mask = np.zeros((len(rows), N), dtype=bool)
        y = np.zeros((len(rows), N), dtype=np.float32)
        for i, (f, _, lab) in enumerate(rows):
            feats[i, :len(f)] = f
            mask[i, :len(f)] = True
            y[i, :len(f)] = attacks.flip_labels(lab) if flip else lab
        own = torch.from_numpy(np.stack([r[1] for r in rows]))
        # the gradient in closed form (head_gradient), no autograd: its first use would
        # cost each UAV process ~15 MB more memory
        with torch.inference_mode():
            z, _, _ = self.model.local.penultimate(torch.from_numpy(feats), own, torch.from_numpy(mask))
            logit = self.head(z).squeeze(-1)
        grad = head_gradient(z.numpy()[mask], logit.numpy()[mask], y[mask], self.pos_weight)
        _trim_heap()
        return grad

    def epsilon_now(self) -> float | None:
        if self.dp_mode == "off":
            return None
        if self.dp_mode == "static":
            return self.dp_eps
        return epsilon_adaptive(self.threat)

    def maybe_update(self, t: float) -> wire.GradUpdate | None:
        """The update to send now, or None (too early, too little data, budget spent)."""
        if t - self.last_send < self.period or len(self.data) < 8:
            return None
        self.last_send = t
        g = self._gradient(flip=self.attack == "labelflip")
        eps = self.epsilon_now()
        # what this UAV would send if it were honest: the colluding attacks estimate the
        # honest updates' statistics from these, noise included (the attackers know the
        # protocol and its public noise scale)
        self.history.append(self._as_sent(g, eps))
        if self.attack in (None, "labelflip", "false-position"):
            if eps is None:
                out = clip_norm(g, self.clip)
            else:
                out = privatize_update(g, self.clip, eps, self.delta, self.rng, self.acct)
                if out is None:
                    self.refused += 1
                    return None
        else:
            out = self._attack(g, eps)
        self.sent += 1
        disc = tuple(sorted(self.suspects))
        self.suspects.clear()
        return wire.GradUpdate(f"uav/{self.uav}", self.uav, self.region, self.version, out.astype(np.float32),
                               len(self.data), round(self.acct.epsilon, 6), disc, eps or 0.0, self.sent)

    def _as_sent(self, g: np.ndarray, eps: float | None) -> np.ndarray:
        """Clipped and noised as an honest release at ``eps`` would be (not accounted:
        an attacker does not care for its own privacy)."""
        out = clip_norm(g, self.clip)
        if eps is not None:
            out = out + self.rng.normal(0.0, gaussian_sigma(eps, self.delta, 2.0 * self.clip), size=g.shape)
        return out

    def _attack(self, g: np.ndarray, eps: float | None) -> np.ndarray:
        """The Byzantine update. The stealthy attacks are noise-matched: they look like an
        honest release (clipped, with the same Gaussian noise) in norm, so a filter cannot
        spot them by the missing noise; scale and gaussian are the blunt ones."""
        a = self.attack
        if a == "signflip":
            return self._as_sent(-g, eps)
        if a == "scale":
            return 50.0 * self._as_sent(g, eps)
        if a == "gaussian":
            return attacks.gaussian(g, self.rng, 10.0 * max(float(np.abs(self._as_sent(g, eps)).mean()), 1e-3) + 1.0)
        hist = np.stack(self.history) if len(self.history) >= 2 else np.stack([g, g * 1.01])
        if a == "alie":
            f = max(self.n_byz, 1)
            return attacks.alie(hist, max(self.region_size, 2 * f + 1), min(f, byzantine_bound(self.region_size) or 1))
        if a == "ipm":
            return self._as_sent(attacks.ipm(hist, 0.5), eps)
        raise ValueError(f"unknown gradient attack {a!r}")
