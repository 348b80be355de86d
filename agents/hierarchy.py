"""Algorithm 2 of the paper: the hierarchical decision of one UAV, per tick.

    Layer 1: N_local <- neighbours within 100 m; risk_local <- DenseT-GAT(s_i, N_local)
             if risk_local > tau_critical (0.8): return reflexiveManeuver(risks)
    Layer 2: N_regional <- k = ceil(log2 n) sparse neighbours; context <- SparseT-GAT(...)
             action from the context
    (Layer 2 learning and layer 3 proofs plug in after the action: issues 4 and 5.)

The reflexive manoeuvre is the geometric controller steered by the per-neighbour risks
(the separation kept from a neighbour grows with its risk). The regional action is the
same controller given the local neighbours, plus the regional neighbours whose
long-horizon conflict probability is high (avoidance beyond the local radius), with a
preferred velocity nudged toward the attention-weighted velocity of velocity-aligned
regional neighbours (coherent group motion).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from .controller import ControllerParams, candidates, choose_velocity, goal_velocity
from .features import TrackTable, own_features
from .policy import TIMES, W_SEP, FastHead, candidate_features, pair_geometry
from .shield import lag_offsets
from .tgat import FastBlock, HFGATModel

LOCAL_RADIUS = 100.0
TAU_CRITICAL = 0.8
MAX_LOCAL = 16


def k_regional(n: int) -> int:
    """k = ceil(log2 n), at least 1."""
    return max(1, math.ceil(math.log2(max(n, 2))))


def select_local(dist: np.ndarray) -> np.ndarray:
    """Indices of layer 1's dense neighbourhood: the MAX_LOCAL nearest of the tracked
    neighbours (``dist``: their distances), within LOCAL_RADIUS."""
    local = np.argsort(dist)[:MAX_LOCAL]
    return local[dist[local] < LOCAL_RADIUS]


def select_regional(ids: np.ndarray, pos: np.ndarray, vel: np.ndarray, own_p: np.ndarray, own_v: np.ndarray,
                    k: int, coordinators: tuple[int, ...] = ()) -> np.ndarray:
    """Indices (into ids) of the sparse neighbours: 3 nearest, 2 most velocity-aligned,
    the region's coordinator(s) heard, then the next nearest up to k."""
    if len(ids) == 0 or k <= 0:
        return np.zeros(0, dtype=int)
    d = np.linalg.norm(pos - own_p, axis=1)
    order = np.argsort(d, kind="stable")
    chosen: list[int] = [int(i) for i in order[:3]]
    sp = np.linalg.norm(vel, axis=1) * max(np.linalg.norm(own_v), 1e-9)
    cos = np.where(sp > 1e-9, vel @ own_v / np.maximum(sp, 1e-9), -1.0)
    for i in np.argsort(-cos, kind="stable"):
        if len(chosen) >= 5:
            break
        if int(i) not in chosen:
            chosen.append(int(i))
    for c in coordinators:
        hit = np.nonzero(ids == c)[0]
        if len(hit) and int(hit[0]) not in chosen:
            chosen.append(int(hit[0]))
    for i in order:
        if len(chosen) >= k:
            break
        if int(i) not in chosen:
            chosen.append(int(i))
    return np.asarray(chosen[:k], dtype=int)


@dataclass
class Decision:
    vcmd: np.ndarray
    reflexive: bool
    risk_local: float
    local_ids: np.ndarray
    local_risk: np.ndarray
    l1_ms: float
    l2_ms: float | None
    regional_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    local_feats: np.ndarray | None = None
    """the layer-1 input windows (experience for local training)"""
    own: np.ndarray | None = None
    regional_conflict: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.float32))
    """layer 2: each regional neighbour's long-horizon conflict probability"""
    neighbour_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    """every tracked neighbour, and its distance now (the experience labeller observes them)"""
    neighbour_dist: np.ndarray = field(default_factory=lambda: np.zeros(0))
    local_z: np.ndarray | None = None
    """with the policy head: its danger network's hidden layer for each local neighbour
    under the chosen velocity (the federated part's input; experience for local training)"""


class HierarchicalPolicy:
    def __init__(self, model: HFGATModel, n_uavs: int, ctrl: ControllerParams, boxes: np.ndarray,
                 tau_critical: float = TAU_CRITICAL, dense_all: bool = False, align_gain: float = 0.15,
                 w_sep: float | None = None, fast_blocks: bool = True, danger_gate_m: float | None = None) -> None:
        self.model = model
        self.k = k_regional(n_uavs)
        self.ctrl = ctrl
        self.boxes = boxes
        self.tau = tau_critical
        self.dense_all = dense_all
        self.align_gain = align_gain
        self.fast = (FastHead(model.policy, W_SEP if w_sep is None else w_sep, danger_gate_m)
                     if model.policy is not None and not dense_all else None)
        """the policy head's numpy forward: with it, the networks choose the velocity"""
        self.blocks = ({id(b): FastBlock(b) for b in (model.local, model.regional)}
                       if self.fast is not None and fast_blocks else {})
        """layers 1 and 2 in numpy for the decision (``fast_blocks``; a test bounds their
        difference from torch's); training keeps torch's, so that it reproduces by seed"""

    def _infer(self, block, tracks: TrackTable, ids: np.ndarray, own: np.ndarray):
        feats = torch.from_numpy(tracks.features(ids))[None]
        mask = torch.ones(1, len(ids), dtype=torch.bool)
        with torch.inference_mode():
            logit, alpha, _ = block(feats, torch.from_numpy(own)[None], mask)
        return torch.sigmoid(logit)[0].numpy(), alpha[0].numpy(), feats[0].numpy()

    def _embed(self, block, tracks: TrackTable, ids: np.ndarray, own: np.ndarray, feats: np.ndarray | None = None):
        """(h_j, h_i, context, risk, windows) of ``block`` over ``ids`` (their windows
        ``feats`` when the caller has them)."""
        fast = self.blocks.get(id(block))
        if fast is not None:
            feats = tracks.features(ids) if feats is None else feats
            h_j, h_i, _, ctx = fast.embed(feats, own)
            risk = 1.0 / (1.0 + np.exp(-fast.risk_logits(h_j, h_i, ctx))) if len(ids) else np.zeros(0, np.float32)
            return h_j, h_i, ctx, risk, feats
        feats = torch.from_numpy(tracks.features(ids) if feats is None else feats)[None]
        with torch.inference_mode():
            h_j, h_i, _, ctx = block.embed(feats, torch.from_numpy(own)[None], torch.ones(1, len(ids), dtype=torch.bool))
            risk = torch.sigmoid(block.risk_logits(h_j, h_i, ctx))[0].numpy()
        return h_j[0].numpy(), h_i[0].numpy(), ctx[0].numpy(), risk, feats[0].numpy()

    def learned_inputs(self, t, pos, vel, goal, tracks: TrackTable, coordinators=()) -> dict:
        """What the policy head reads at one decision (also what its training records):
        the local neighbours' embeddings and risks, the context (layer 2's, or layer 1's
        when the risk calls for the reflexive manoeuvre), the candidates and their
        features, and the pair geometry; ``l1_ms``: the CPU time of layer 1's part."""
        c0 = time.thread_time()
        ids, npos, nvel, _ = tracks.current(t)
        gd = goal - pos
        own = own_features(vel, gd / max(np.linalg.norm(gd), 1e-9))
        dist = np.linalg.norm(npos - pos, axis=1) if len(ids) else np.zeros(0)
        local = select_local(dist)
        h_j, h_i, ctx, risk, feats = self._embed(self.model.local, tracks, ids[local], own)
        risk_local = float(risk.max()) if len(risk) else 0.0
        v_pref = goal_velocity(pos, goal, self.boxes, self.ctrl)
        cand = candidates(v_pref, vel, self.ctrl)
        off = lag_offsets(cand - vel, TIMES)[0]             # the UAV's lag under each candidate, for both uses
        x = {"ids": ids, "dist": dist, "local": local, "own": own, "h_j": h_j, "h_i": h_i, "risk": risk,
             "feats": feats, "risk_local": risk_local, "reflexive": risk_local > self.tau, "cand": cand,
             "cfeat": candidate_features(pos, cand, v_pref, vel, self.boxes, self.ctrl, offsets=off),
             "rel_p": npos[local] - pos, "nvel": nvel[local],
             "geom": pair_geometry(npos[local] - pos, vel, cand, nvel[local], offsets=off),
             "ctx": ctx, "regional": np.zeros(0, dtype=int), "conflict": np.zeros(0, dtype=np.float32),
             "l1_ms": (time.thread_time() - c0) * 1e3}
        if not x["reflexive"]:
            reg = select_regional(ids, npos, nvel, pos, vel, self.k, coordinators)
            x["regional"] = reg
            if len(reg):
                # a window depends on its neighbour alone: those of the local neighbours are reused
                at = np.full(len(ids), -1)
                at[local] = np.arange(len(local))
                w = at[reg]
                rfeats = feats[w] if (w >= 0).all() else None
                _, _, x["ctx"], x["conflict"], _ = self._embed(self.model.regional, tracks, ids[reg], own, rfeats)
        return x

    def _decide_learned(self, t, pos, vel, goal, tracks: TrackTable, coordinators) -> Decision:
        """Algorithm 2 with the policy head choosing the velocity (issue 21): layer 1's
        risk above tau gives the candidate of least danger over the local neighbours;
        otherwise the candidate of least cost, its preference read with layer 2's context."""
        c0 = time.thread_time()
        x = self.learned_inputs(t, pos, vel, goal, tracks, coordinators)
        cost, _ = self.fast.cost(x["h_j"], x["h_i"], x["ctx"], x["geom"], x["cfeat"], reflexive=x["reflexive"])
        k = int(np.argmin(cost))
        z = self.fast.danger_hidden(x["h_j"], x["geom"][k:k + 1])[0] if len(x["local"]) else None
        ms = (time.thread_time() - c0) * 1e3
        ids, local = x["ids"], x["local"]
        l1 = ms if x["reflexive"] else x["l1_ms"]
        return Decision(x["cand"][k], x["reflexive"], x["risk_local"], ids[local], x["risk"],
                        l1, None if x["reflexive"] else ms - l1, ids[x["regional"]],
                        local_feats=x["feats"] if len(local) else None, own=x["own"],
                        regional_conflict=x["conflict"], neighbour_ids=ids, neighbour_dist=x["dist"], local_z=z)

    def decide(self, t: float, pos: np.ndarray, vel: np.ndarray, goal: np.ndarray, tracks: TrackTable,
               coordinators: tuple[int, ...] = ()) -> Decision:
        if self.fast is not None:
            return self._decide_learned(t, pos, vel, goal, tracks, coordinators)
        c0 = time.thread_time()
        ids, npos, nvel, _ = tracks.current(t)
        gd = goal - pos
        own = own_features(vel, gd / max(np.linalg.norm(gd), 1e-9))
        # ---------------- layer 1: dense T-GAT over the local neighbourhood
        dist = np.linalg.norm(npos - pos, axis=1) if len(ids) else np.zeros(0)
        if self.dense_all:
            local = np.argsort(dist)
        else:
            local = select_local(dist)
        feats = None
        if len(local):
            risk, _, feats = self._infer(self.model.local, tracks, ids[local], own)
        else:
            risk = np.zeros(0, dtype=np.float32)
        risk_local = float(risk.max()) if len(risk) else 0.0
        c1 = time.thread_time()
        if risk_local > self.tau:
            # reflexive manoeuvre: keep more room from the neighbours the layer finds risky
            radius = self.ctrl.safety_radius * (1.0 + risk)
            v, _ = choose_velocity(pos, vel, goal, npos[local], nvel[local], self.boxes, self.ctrl, True, radius)
            return Decision(v, True, risk_local, ids[local], risk, (time.thread_time() - c0) * 1e3, None,
                            local_feats=feats, own=own, neighbour_ids=ids, neighbour_dist=dist)
        # ---------------- layer 2: sparse T-GAT over k regional neighbours
        reg = select_regional(ids, npos, nvel, pos, vel, self.k, coordinators) if not self.dense_all else np.zeros(0, int)
        v_pref = goal_velocity(pos, goal, self.boxes, self.ctrl)
        extra = np.zeros(0, dtype=int)
        conflict = np.zeros(0, dtype=np.float32)
        if len(reg):
            conflict, alpha, _ = self._infer(self.model.regional, tracks, ids[reg], own)
            # avoidance beyond the local radius: regional neighbours in long-horizon conflict
            extra = reg[(conflict > 0.5) & ~np.isin(reg, local)]
            # coherent group motion: toward the attention-weighted velocity of aligned neighbours
            rv = nvel[reg]
            sp = np.linalg.norm(rv, axis=1) * max(np.linalg.norm(vel), 1e-9)
            aligned = (rv @ vel) > 0.7 * sp
            if aligned.any() and np.linalg.norm(v_pref) > 1e-6:
                w = alpha * aligned
                w = w / max(w.sum(), 1e-9)
                nudge = (w[:, None] * (rv - vel)).sum(axis=0)
                nudge[2] = 0.0
                v_pref = v_pref + self.align_gain * nudge
        use = np.concatenate([local, extra])
        v, _ = choose_velocity(pos, vel, goal, npos[use], nvel[use], self.boxes, self.ctrl, True, v_pref=v_pref)
        c2 = time.thread_time()
        return Decision(v, False, risk_local, ids[local], risk, (c1 - c0) * 1e3, (c2 - c1) * 1e3, ids[reg],
                        local_feats=feats, own=own, regional_conflict=conflict, neighbour_ids=ids, neighbour_dist=dist)
