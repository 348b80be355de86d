"""Layers 1 and 2: temporal graph attention (torch).

Both layers share one block: a temporal encoder (a GRU over the T ticks of each
neighbour's window) gives h_j; the UAV's own state gives h_i; eq. 1 of the paper gives
the attention of i over its neighbours,

    alpha_ij = softmax_j( (W_q h_i)^T (W_k h_j) / sqrt(d_k) ),

and the attention-weighted values form the context c_i = sum_j alpha_ij W_v h_j. A risk
head reads [h_j, c_i, h_i] and gives each neighbour's probability of coming within the
safety radius inside the horizon.

- Layer 1 (``DenseTGAT``): dense over the local neighbours (within 100 m).
- Layer 2 (``SparseTGAT``): over the k = ceil(log2 n) regional neighbours, with a longer
  horizon; its context and per-neighbour conflict probabilities shape the action.

Shapes:
    feats (B, N, T, F)   own (B, N_OWN)   mask (B, N) bool
    -> risk (B, N) in [0, 1], alpha (B, N) (rows sum to 1 over the mask), context (B, D)
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from .features import N_FEATURES, N_OWN


@dataclass(frozen=True)
class TGATConfig:
    hidden: int = 32
    """temporal embedding size"""
    d_k: int = 16
    """query/key size of eq. 1"""
    window: int = 8
    """ticks per neighbour window"""
    radius: float = 3.0
    """safety radius of the labels, m"""
    horizon: float = 3.0
    """label horizon, s"""


class TGATBlock(nn.Module):
    def __init__(self, cfg: TGATConfig) -> None:
        super().__init__()
        self.cfg = cfg
        h = cfg.hidden
        self.temporal = nn.GRU(N_FEATURES, h, batch_first=True)
        self.own = nn.Sequential(nn.Linear(N_OWN, h), nn.ReLU(), nn.Linear(h, h))
        self.W_q = nn.Linear(h, cfg.d_k, bias=False)
        self.W_k = nn.Linear(h, cfg.d_k, bias=False)
        self.W_v = nn.Linear(h, h, bias=False)
        self.head = nn.Sequential(nn.Linear(3 * h, h), nn.ReLU(), nn.Linear(h, 1))

    def forward(self, feats: torch.Tensor, own: torch.Tensor, mask: torch.Tensor):
        z, alpha, context = self.penultimate(feats, own, mask)
        return self.head[-1](z).squeeze(-1), alpha, context

    def embed(self, feats: torch.Tensor, own: torch.Tensor, mask: torch.Tensor):
        """The neighbours' temporal embeddings h_j (B, N, h), the UAV's own h_i (B, h), the
        attention alpha (B, N) of eq. 1 and the context (B, h); N may be 0."""
        B, N, T, F = feats.shape
        h_i = self.own(own)                                      # (B, h)
        if N == 0:
            return feats.new_zeros(B, 0, self.cfg.hidden), h_i, feats.new_zeros(B, 0), feats.new_zeros(B, self.cfg.hidden)
        _, h_last = self.temporal(feats.reshape(B * N, T, F))
        h_j = h_last[-1].reshape(B, N, -1)                      # (B, N, h)
        logits = torch.einsum("bd,bnd->bn", self.W_q(h_i), self.W_k(h_j)) / math.sqrt(self.cfg.d_k)
        logits = logits.masked_fill(~mask, float("-inf"))
        alpha = torch.softmax(logits, dim=1)
        alpha = torch.nan_to_num(alpha, nan=0.0)                 # a row with no neighbour
        context = torch.einsum("bn,bnd->bd", alpha, self.W_v(h_j))
        return h_j, h_i, alpha, context

    def risk_logits(self, h_j: torch.Tensor, h_i: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        """The risk head on embeddings ``embed`` gave: (B, N) logits."""
        B, N = h_j.shape[:2]
        x = torch.cat([h_j, context[:, None, :].expand(B, N, -1), h_i[:, None, :].expand(B, N, -1)], dim=-1)
        return self.head(x).squeeze(-1)

    def penultimate(self, feats: torch.Tensor, own: torch.Tensor, mask: torch.Tensor):
        """The risk head's last hidden activations z (B, N, h), with alpha and the context;
        the risk logit is head[-1](z) (the federated part is that last linear layer)."""
        B, N = feats.shape[:2]
        h_j, h_i, alpha, context = self.embed(feats, own, mask)
        x = torch.cat([h_j, context[:, None, :].expand(B, N, -1), h_i[:, None, :].expand(B, N, -1)], dim=-1)
        return self.head[:-1](x), alpha, context


class DenseTGAT(TGATBlock):
    """Layer 1: dense attention over the local neighbourhood."""


class SparseTGAT(TGATBlock):
    """Layer 2: sparse attention over k = ceil(log2 n) regional neighbours."""


class HFGATModel(nn.Module):
    """Both layers, saved and loaded together as one checkpoint; with ``policy``, also the
    policy head that scores the candidate velocities (``agents.policy``, issue 21)."""

    def __init__(self, local: TGATConfig, regional: TGATConfig, policy: bool = False) -> None:
        super().__init__()
        self.local_cfg, self.regional_cfg = local, regional
        self.local = DenseTGAT(local)
        self.regional = SparseTGAT(regional)
        self.policy = None
        if policy:
            from .policy import PolicyHead

            self.policy = PolicyHead(local.hidden)

    def save(self, path, meta: dict) -> None:
        torch.save({"local": asdict(self.local_cfg), "regional": asdict(self.regional_cfg),
                    "policy": self.policy is not None,
                    "state": {k: v.half() if v.is_floating_point() else v for k, v in self.state_dict().items()},
                    "meta": meta}, path)

    @classmethod
    def load(cls, path) -> tuple["HFGATModel", dict]:
        ck = torch.load(path, map_location="cpu", weights_only=True)
        m = cls(TGATConfig(**ck["local"]), TGATConfig(**ck["regional"]), policy=ck.get("policy") is True)
        m.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in ck["state"].items()})
        m.eval()
        return m, ck.get("meta", {})


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


class FastBlock:
    """``TGATBlock.embed`` and ``risk_logits`` in numpy for one UAV's decision (B = 1, every
    neighbour real): the same float32 arithmetic without torch's per-module and per-call
    overhead, which was half of a decision's CPU time (docs/design-policy.md). The arrays
    are views of the torch weights, so a federated update made in place shows here."""

    def __init__(self, block: TGATBlock) -> None:
        def w(m):
            return m.weight.detach().numpy()

        gru = block.temporal
        self.h = block.cfg.hidden
        self.w_ih, self.w_hh = gru.weight_ih_l0.detach().numpy().T, gru.weight_hh_l0.detach().numpy().T
        self.b_ih, self.b_hh = gru.bias_ih_l0.detach().numpy(), gru.bias_hh_l0.detach().numpy()
        self.own1, self.own1_b = w(block.own[0]).T, block.own[0].bias.detach().numpy()
        self.own2, self.own2_b = w(block.own[2]).T, block.own[2].bias.detach().numpy()
        self.wq, self.wk, self.wv = w(block.W_q).T, w(block.W_k).T, w(block.W_v).T
        self.scale = np.float32(1.0 / math.sqrt(block.cfg.d_k))
        head1 = w(block.head[0]).T                                      # (3h, h): rows for [h_j, context, h_i]
        self.head_j, self.head_c, self.head_i = head1[:self.h], head1[self.h:2 * self.h], head1[2 * self.h:]
        self.head1_b = block.head[0].bias.detach().numpy()
        self.head2, self.head2_b = w(block.head[2]).T, block.head[2].bias.detach().numpy()

    def embed(self, feats: np.ndarray, own: np.ndarray):
        """feats (N, T, F), own (N_OWN,) -> h_j (N, h), h_i (h,), alpha (N,), context (h,)."""
        h_i = np.maximum(own @ self.own1 + self.own1_b, 0.0) @ self.own2 + self.own2_b
        n, H = len(feats), self.h
        if n == 0:
            z = np.zeros(0, np.float32)
            return np.zeros((0, H), np.float32), h_i, z, np.zeros(H, np.float32)
        gi = np.swapaxes(feats @ self.w_ih + self.b_ih, 0, 1)           # (T, N, 3h): r, z, n gates
        h = None
        for g in gi:
            # from h = 0 the first step's hidden product is the bias and u * h vanishes, exactly
            gh = self.b_hh if h is None else h @ self.w_hh + self.b_hh
            ru = _sigmoid(g[:, :2 * H] + gh[..., :2 * H])                # the reset and update gates at once
            c = np.tanh(g[:, 2 * H:] + ru[:, :H] * gh[..., 2 * H:])
            u = ru[:, H:]
            h = (1.0 - u) * c if h is None else (1.0 - u) * c + u * h
        logits = (h @ self.wk) @ (h_i @ self.wq) * self.scale
        e = np.exp(logits - logits.max())
        alpha = e / e.sum()
        return h, h_i, alpha, alpha @ (h @ self.wv)

    def risk_logits(self, h_j: np.ndarray, h_i: np.ndarray, context: np.ndarray) -> np.ndarray:
        """(N,) the risk head's logits on ``embed``'s output."""
        x = np.maximum(h_j @ self.head_j + (context @ self.head_c + h_i @ self.head_i + self.head1_b), 0.0)
        return (x @ self.head2 + self.head2_b)[:, 0]
