"""Training the policy head (issue 21) by imitation of the privileged expert, with DAgger:
fly the current policy in the in-process world core (the world's dynamics, sensing and
radio, and the UAVs' own track tables, as deployed), label every visited state with the
expert's cost of each of the UAV's candidates, aggregate, retrain. The first iteration
flies the expert itself; later ones the policy, mixed with the expert at a decaying rate.

The inputs are exactly what a UAV computes in flight (``agents.policy``); the labels use
the world's true state (the expert) and the world's trajectory (the danger head's
auxiliary labels: did that neighbour come within the radius within the horizon of the
candidate the UAV flew).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import numpy as np
import torch

from agents.agent import Agent, AgentConfig
from agents.controller import ControllerParams
from agents.hierarchy import HierarchicalPolicy
from agents.policy import HORIZON_S, PolicyHead
from agents.tgat import HFGATModel
from hfgat.expert import ExpertParams, plan
from hfgat.metrics import RISK_HORIZON_S, RISK_RADIUS_M, truth_labels
from hfgat.wire import Action

T_EXPERT = 0.05
"""temperature of the expert's target distribution over candidates (its cost units)"""


@dataclass
class Sample:
    tick: int
    uav: int
    ids: np.ndarray          # (N,) neighbour ids
    h_j: np.ndarray          # (N, H) float16
    h_i: np.ndarray          # (H,)
    ctx: np.ndarray          # (H,)
    rel_p: np.ndarray        # (N, 3)
    nvel: np.ndarray         # (N, 3)
    cand: np.ndarray         # (M, 3)
    cfeat: np.ndarray        # (M, C)
    cost: np.ndarray         # (M,) the expert's
    flown: int


def rollout(scenario: str, n: int, duration: float, params: dict, seed: int, model: HFGATModel, mix: float,
            every: int, expert: ExpertParams = ExpertParams()):
    """One mission: (samples, the world's trajectory, per-UAV results, spec). The policy
    is ``model.policy`` (None: the expert flies alone); ``mix``: the chance per decision
    that the expert's choice is flown instead of the policy's."""
    from sim_world import spec as world_spec
    from sim_world.world import World

    spec = world_spec.load(scenario, {"uavs": n, "duration": duration, "seed": seed, "params": params})
    w = World(spec)
    rng = np.random.default_rng([seed, 2101])
    ctrl = ControllerParams(cruise_speed=w.sc.cruise_speed, v_max=spec.dynamics.v_max, planar=w.sc.planar)
    boxes = np.asarray(w.sc.boxes, dtype=float).reshape(-1, 6)
    agents = [Agent(AgentConfig(run="imitate", uav=i, connect=(), seed=seed, boxes=tuple(map(tuple, boxes)),
                                controller=ctrl, stack="geometric", n_uavs=n)) for i in range(n)]
    pol = HierarchicalPolicy(model, n, ctrl, boxes)
    samples: list[Sample] = []
    while not w.done():
        obs = w.observations()
        per = {}
        for o in obs:
            a = agents[o.uav]
            a.perceive(o)
            per[o.uav] = pol.learned_inputs(o.t, np.asarray(o.pos), np.asarray(o.vel), np.asarray(o.goal), a.tracks,
                                            a.coordinators)
        _, ranked = plan(w.pos, w.vel, w.sc.goals, w.alive, boxes, ctrl, expert,
                         cands={i: x["cand"] for i, x in per.items()})
        costs = {i: c for i, _, c in ranked}
        for o in obs:
            x = per[o.uav]
            if pol.fast is None or rng.random() < mix:
                k = int(np.argmin(costs[o.uav]))
            else:
                k = int(np.argmin(pol.fast.cost(x["h_j"], x["h_i"], x["ctx"], x["geom"], x["cfeat"],
                                                reflexive=x["reflexive"])[0]))
            w.apply_action(Action("imitate", o.tick, o.uav, tuple(x["cand"][k]), 0.0))
            if w.tick % every == 0 and not x["reflexive"]:
                samples.append(Sample(w.tick, o.uav, x["ids"][x["local"]], x["h_j"].astype(np.float16), x["h_i"],
                                      x["ctx"], x["rel_p"].astype(np.float32), x["nvel"].astype(np.float32),
                                      x["cand"].astype(np.float32), x["cfeat"], costs[o.uav], k))
        w.advance_tick()
    return samples, np.asarray(w.trajectory), w.uav_results(), spec


def danger_labels(samples: list[Sample], traj: np.ndarray, dt: float) -> list[np.ndarray]:
    """Per sample, per neighbour: did it come within the risk radius within the horizon?"""
    k = np.concatenate([np.full(len(s.ids), s.tick) for s in samples]) if samples else np.zeros(0, int)
    i = np.concatenate([np.full(len(s.ids), s.uav) for s in samples]) if samples else np.zeros(0, int)
    j = np.concatenate([s.ids for s in samples]) if samples else np.zeros(0, int)
    flat = truth_labels(traj, k.astype(int), i.astype(int), j.astype(int), int(round(RISK_HORIZON_S / dt)),
                        RISK_RADIUS_M)
    out, at = [], 0
    for s in samples:
        out.append(flat[at:at + len(s.ids)])
        at += len(s.ids)
    return out


def _geometry_t(rel_p: torch.Tensor, nvel: torch.Tensor, cand: torch.Tensor) -> torch.Tensor:
    """``agents.policy.pair_geometry`` in torch, batched: (B, N, 3), (B, N, 3), (B, M, 3)
    -> (B, M, N, 6)."""
    rel_v = nvel[:, None] - cand[:, :, None]
    rp = rel_p[:, None].expand_as(rel_v)
    vv = (rel_v * rel_v).sum(-1)
    t = torch.where(vv > 1e-9, -(rp * rel_v).sum(-1) / vv.clamp_min(1e-9), torch.zeros_like(vv)).clamp(0, HORIZON_S)
    d = torch.linalg.norm(rp + rel_v * t[..., None], dim=-1)
    dist = torch.linalg.norm(rel_p, dim=-1)[:, None].expand_as(d)
    closing = -(rp * rel_v).sum(-1) / dist.clamp_min(1e-6)
    return torch.stack([d / 10.0, t / HORIZON_S, dist / 50.0, closing / 20.0, torch.exp(-d / 2.0),
                        torch.exp(-dist / 5.0)], dim=-1)


def batch(samples: list[Sample], labels: list[np.ndarray], idx: np.ndarray) -> dict:
    B = len(idx)
    N = max(1, max(len(samples[q].ids) for q in idx))
    M = max(len(samples[q].cand) for q in idx)
    H = samples[idx[0]].h_i.shape[0]
    C = samples[idx[0]].cfeat.shape[1]
    out = {"h_j": np.zeros((B, N, H), np.float32), "h_i": np.zeros((B, H), np.float32),
           "ctx": np.zeros((B, H), np.float32), "rel_p": np.full((B, N, 3), 1e3, np.float32),
           "nvel": np.zeros((B, N, 3), np.float32), "cand": np.zeros((B, M, 3), np.float32),
           "cfeat": np.zeros((B, M, C), np.float32), "cost": np.full((B, M), np.inf, np.float32),
           "mask": np.zeros((B, N), bool), "cmask": np.zeros((B, M), bool), "flown": np.zeros(B, np.int64),
           "y": np.zeros((B, N), np.float32)}
    for r, q in enumerate(idx):
        s, n, m = samples[q], len(samples[q].ids), len(samples[q].cand)
        out["h_j"][r, :n], out["h_i"][r], out["ctx"][r] = s.h_j, s.h_i, s.ctx
        out["rel_p"][r, :n], out["nvel"][r, :n] = s.rel_p, s.nvel
        out["cand"][r, :m], out["cfeat"][r, :m], out["cost"][r, :m] = s.cand, s.cfeat, s.cost
        out["mask"][r, :n], out["cmask"][r, :m], out["flown"][r] = True, True, s.flown
        out["y"][r, :n] = labels[q]
    return {k: torch.from_numpy(v) for k, v in out.items()}


def fit(head: PolicyHead, samples: list[Sample], labels: list[np.ndarray], epochs: int, seed: int,
        batch_size: int = 128, lr: float = 3e-3) -> list[float]:
    """Train ``head`` on the aggregated samples: cross entropy against the expert's
    softmax over candidates, plus the danger head's BCE on the pairs of the flown
    candidate. Returns the mean loss per epoch."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    opt = torch.optim.Adam(head.parameters(), lr=lr)
    losses = []
    for _ in range(epochs):
        order = rng.permutation(len(samples))
        tot = []
        for b in range(0, len(order), batch_size):
            x = batch(samples, labels, order[b:b + batch_size])
            geom = _geometry_t(x["rel_p"], x["nvel"], x["cand"])
            cost, logit = head(x["h_j"], x["h_i"], x["ctx"], geom, x["cfeat"], x["mask"])
            cost = cost.masked_fill(~x["cmask"], 1e4)
            target = torch.softmax(-(x["cost"].masked_fill(~x["cmask"], 1e4)) / T_EXPERT, dim=1)
            ce = -(target * torch.log_softmax(-cost, dim=1)).sum(1).mean()
            flown = logit[torch.arange(len(logit)), x["flown"]]                    # (B, N)
            bce = torch.nn.functional.binary_cross_entropy_with_logits(flown, x["y"], reduction="none")
            bce = (bce * x["mask"]).sum() / x["mask"].sum().clamp_min(1)
            loss = ce + bce
            opt.zero_grad()
            loss.backward()
            opt.step()
            tot.append(float(loss.detach()))
        losses.append(float(np.mean(tot)))
    return losses


def score(results: list[dict]) -> dict:
    tg = [u["time_to_goal_s"] for u in results if u["time_to_goal_s"] is not None]
    return {"collision_rate": float(np.mean([u["collided"] for u in results])),
            "success_rate": float(np.mean([u["success"] for u in results])),
            "mean_time_to_goal_s": float(np.mean(tg)) if tg else None}


def dagger(model: HFGATModel, runs, iterations: int, epochs: int, seed: int, every: int = 3,
           log=sys.stderr) -> tuple[PolicyHead, list[dict]]:
    """The DAgger loop over the training ``runs`` ((scenario, n, duration, params) each)."""
    head = PolicyHead(model.local_cfg.hidden)
    data: list[Sample] = []
    model.policy = None                 # the first iteration: the expert alone
    labels: list[np.ndarray] = []
    history = []
    for it in range(iterations):
        mix = 1.0 if it == 0 else 0.5 ** it
        flown = []
        for r, (scenario, n, duration, params) in enumerate(runs):
            t0 = time.monotonic()
            s, traj, res, spec = rollout(scenario, n, duration, params, seed * 1000 + 10 * it + r, model, mix, every)
            data += s
            labels += danger_labels(s, traj, 1.0 / spec.world.decision_hz)
            flown.append({"scenario": scenario, "uavs": n, **score(res), "wall_s": round(time.monotonic() - t0, 1)})
            print(f"  iteration {it} ({'expert' if it == 0 else f'policy, expert mix {mix:.2f}'}) {scenario} {n}: "
                  f"{flown[-1]}", file=log, flush=True)
        loss = fit(head, data, labels, epochs, seed + it)
        model.policy = head.eval()
        history.append({"iteration": it, "mix": mix, "samples": len(data), "loss": loss, "flown": flown})
        print(f"  iteration {it}: {len(data)} samples, loss {loss[0]:.3f} -> {loss[-1]:.3f}", file=log, flush=True)
    return head, history

