"""Training the policy head (issue 21) with DAgger on privileged hindsight: fly the current
policy in the in-process world core (the world's dynamics, sensing and radio, and the
UAVs' own track tables, as deployed), label every visited state from the world's ground
truth, aggregate, retrain. The first iteration flies the privileged expert
(``hfgat.expert``); later ones the policy, mixed with the expert at a decaying rate.

The inputs are exactly what a UAV computes in flight (``agents.policy``). The labels, for
every candidate of every sample and every neighbour: the separation penalty of the
closest distance the UAV would have come to that neighbour's *true* future path (the
world's trajectory) flying the candidate through the autopilot's lag (the danger's
target), and the expert's cost of the deviation and the obstacles (the preference's).
In flight each UAV learns the same danger from its own hindsight (``agents.federated``).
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
from agents.policy import HORIZON_S, PolicyHead, pair_geometry, pref_target, separation_penalty
from agents.shield import closest, limited_paths
from agents.tgat import HFGATModel
from hfgat.expert import ExpertParams, plan
from hfgat.metrics import mission_score
from hfgat.wire import Action


ROLLOUT_W_SEP = 4.0
"""the danger's weight in the cost the DAgger iterations fly: bolder than flight's
(``agents.policy.W_SEP``), so that training visits closer encounters than flight will"""


@dataclass
class Sample:
    tick: int
    uav: int
    ids: np.ndarray          # (N,) neighbour ids
    h_j: np.ndarray          # (N, H) float16
    h_i: np.ndarray          # (H,)
    ctx: np.ndarray          # (H,)
    rel_p: np.ndarray        # (N, 3) as sensed
    nvel: np.ndarray         # (N, 3) as sensed
    vel: np.ndarray          # (3,) the UAV's, as it measures it
    cand: np.ndarray         # (M, 3)
    cfeat: np.ndarray        # (M, C)
    true_pos: np.ndarray     # (3,) the world's
    true_vel: np.ndarray     # (3,)
    true_nvel: np.ndarray    # (N, 3) the neighbours', the world's
    danger: np.ndarray | None = None     # (M, N) float16, the target


def rollout(scenario: str, n: int, duration: float, params: dict, seed: int, model: HFGATModel, mix: float,
            every: int, expert: ExpertParams = ExpertParams()):
    """One mission: (samples, per-UAV results, spec). The policy is ``model.policy`` (None:
    the expert flies alone); ``mix``: the chance per decision that the expert's command is
    flown instead of the policy's. Every ``every``-th tick's decisions are samples, their
    danger targets filled from the mission's trajectory."""
    from sim_world import spec as world_spec
    from sim_world.world import World

    spec = world_spec.load(scenario, {"uavs": n, "duration": duration, "seed": seed, "params": params})
    w = World(spec)
    rng = np.random.default_rng([seed, 2101])
    ctrl = ControllerParams(cruise_speed=w.sc.cruise_speed, v_max=spec.dynamics.v_max, planar=w.sc.planar)
    boxes = np.asarray(w.sc.boxes, dtype=float).reshape(-1, 6)
    agents = [Agent(AgentConfig(run="imitate", uav=i, connect=(), seed=seed, boxes=tuple(map(tuple, boxes)),
                                controller=ctrl, stack="geometric", n_uavs=n)) for i in range(n)]
    pol = HierarchicalPolicy(model, n, ctrl, boxes, w_sep=ROLLOUT_W_SEP, fast_blocks=False)
    samples: list[Sample] = []
    threads = torch.get_num_threads()
    torch.set_num_threads(1)            # one small decision at a time: more threads only contend
    try:
        _fly(w, agents, pol, boxes, ctrl, expert, rng, mix, every, samples)
    finally:
        torch.set_num_threads(threads)
    hindsight(samples, np.asarray(w.trajectory), spec.world.decision_hz)
    return samples, w.uav_results(), spec


def _fly(w, agents, pol, boxes, ctrl, expert, rng, mix, every, samples) -> None:
    while not w.done():
        obs = w.observations()
        cmds = plan(w.pos, w.vel, w.sc.goals, w.alive, boxes, ctrl, expert)[0] if mix > 0 else None
        for o in obs:
            a = agents[o.uav]
            a.perceive(o)
            x = pol.learned_inputs(o.t, np.asarray(o.pos), np.asarray(o.vel), np.asarray(o.goal), a.tracks,
                                   a.coordinators)
            if pol.fast is None or (mix > 0 and rng.random() < mix):
                v = cmds[o.uav]
            else:
                v = x["cand"][int(np.argmin(pol.fast.cost(x["h_j"], x["h_i"], x["ctx"], x["geom"], x["cfeat"],
                                                          reflexive=x["reflexive"])[0]))]
            pos, vel = np.asarray(o.pos), np.asarray(o.vel)
            report = a.radio_report(o.t, pos, vel, pos + x["rel_p"])
            w.apply_action(Action("imitate", o.tick, o.uav, tuple(v), 0.0, report=report))
            if w.tick % every == 0 and len(x["local"]):
                samples.append(Sample(w.tick, o.uav, x["ids"][x["local"]], x["h_j"].astype(np.float16), x["h_i"],
                                      x["ctx"], x["rel_p"].astype(np.float32), x["nvel"].astype(np.float32),
                                      np.asarray(o.vel, np.float32), x["cand"].astype(np.float32), x["cfeat"],
                                      w.pos[o.uav].copy(), w.vel[o.uav].copy(), w.vel[x["ids"][x["local"]]].copy()))
        w.advance_tick()


def hindsight(samples: list[Sample], traj: np.ndarray, hz: float) -> None:
    """Fill each sample's danger target: per candidate and neighbour, the separation
    penalty of the closest the UAV's true path through the limited lag under the candidate comes
    to the neighbour, the worse of two futures of the neighbour: its true path (``traj``
    (K, n, 3) per tick: what it did, reacting to the UAV as it did) and its true state
    held at constant velocity (what it would do if it did not react). The second keeps
    the danger from counting on a neighbour that will not give way. The closest distance
    is taken along the segments between ticks over the horizon, so that a pair that
    passes between two ticks counts."""
    steps = np.arange(round(HORIZON_S * hz) + 1)
    t = steps / hz
    for s in samples:
        idx = np.minimum(s.tick + steps, len(traj) - 1)
        did = traj[idx][:, s.ids].transpose(1, 0, 2)                            # (N, K, 3)
        held = traj[s.tick, s.ids][:, None] + s.true_nvel[:, None] * t[:, None]
        own = limited_paths(s.true_pos, s.true_vel, s.cand.astype(float), t)[0][:, None]   # (M, 1, K, 3), from now
        d = np.minimum(closest(did[None] - own).min(axis=2), closest(held[None] - own).min(axis=2))   # (M, N)
        s.danger = separation_penalty(d).astype(np.float16)


def batch(samples: list[Sample], idx: np.ndarray) -> dict:
    """Padded tensors of the samples ``idx``, the pair geometry computed as in flight."""
    B = len(idx)
    N = max(1, max(len(samples[q].ids) for q in idx))
    M = max(len(samples[q].cand) for q in idx)
    H = samples[idx[0]].h_i.shape[0]
    C = samples[idx[0]].cfeat.shape[1]
    out = {"h_j": np.zeros((B, N, H), np.float32), "h_i": np.zeros((B, H), np.float32),
           "ctx": np.zeros((B, H), np.float32), "rel_p": np.full((B, N, 3), 1e3, np.float32),
           "nvel": np.zeros((B, N, 3), np.float32), "vel": np.zeros((B, 3), np.float32),
           "cand": np.zeros((B, M, 3), np.float32), "cfeat": np.zeros((B, M, C), np.float32),
           "mask": np.zeros((B, N), bool), "cmask": np.zeros((B, M), bool), "danger": np.zeros((B, M, N), np.float32)}
    for r, q in enumerate(idx):
        s, n, m = samples[q], len(samples[q].ids), len(samples[q].cand)
        out["h_j"][r, :n], out["h_i"][r], out["ctx"][r] = s.h_j, s.h_i, s.ctx
        out["rel_p"][r, :n], out["nvel"][r, :n], out["vel"][r] = s.rel_p, s.nvel, s.vel
        out["cand"][r, :m], out["cfeat"][r, :m] = s.cand, s.cfeat
        out["mask"][r, :n], out["cmask"][r, :m], out["danger"][r, :m, :n] = True, True, s.danger
    out["geom"] = pair_geometry(out["rel_p"], out["vel"], out["cand"], out["nvel"])
    out["pref"] = pref_target(out["cfeat"])
    return {k: torch.from_numpy(v) for k, v in out.items()}


NEAR_WEIGHT = 0.0
"""the weight of the pairs whose target penalty is not zero (rare, and the ones that matter)"""


def fit(head: PolicyHead, samples: list[Sample], epochs: int, seed: int, batch_size: int = 64,
        lr: float = 3e-3) -> list[float]:
    """Train ``head`` on the aggregated samples: the danger's binary cross entropy against
    the hindsight penalty (soft labels) over every candidate and neighbour, plus the
    preference's squared error against the expert's deviation and obstacle cost. Returns
    the mean loss per epoch."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    opt = torch.optim.Adam(head.parameters(), lr=lr)
    losses = []
    for _ in range(epochs):
        order = rng.permutation(len(samples))
        tot = []
        for b in range(0, len(order), batch_size):
            x = batch(samples, order[b:b + batch_size])
            _, logit, pref = head(x["h_j"], x["h_i"], x["ctx"], x["geom"], x["cfeat"], x["mask"])
            pair = (x["cmask"][:, :, None] & x["mask"][:, None, :]).float()
            wgt = pair * (1.0 + NEAR_WEIGHT * (x["danger"] > 0).float())
            bce = torch.nn.functional.binary_cross_entropy_with_logits(logit, x["danger"], reduction="none")
            bce = (bce * wgt).sum() / wgt.sum().clamp_min(1)
            mse = (((pref - x["pref"]) ** 2) * x["cmask"]).sum() / x["cmask"].sum().clamp_min(1)
            loss = bce + mse
            opt.zero_grad()
            loss.backward()
            opt.step()
            tot.append(float(loss.detach()))
        losses.append(float(np.mean(tot)))
    return losses


def dagger(model: HFGATModel, runs, iterations: int, epochs: int, seed: int, every: int = 3,
           log=sys.stderr) -> tuple[PolicyHead, list[dict]]:
    """The DAgger loop over the training ``runs`` ((scenario, n, duration, params) each)."""
    head = PolicyHead(model.local_cfg.hidden)
    data: list[Sample] = []
    model.policy = None                 # the first iteration: the expert alone
    history = []
    for it in range(iterations):
        mix = 1.0 if it == 0 else 0.5 ** it
        flown = []
        for r, (scenario, n, duration, params) in enumerate(runs):
            t0 = time.monotonic()
            s, res, spec = rollout(scenario, n, duration, params, seed * 1000 + 10 * it + r, model, mix, every)
            data += s
            flown.append({"scenario": scenario, "uavs": n, **mission_score(res), "wall_s": round(time.monotonic() - t0, 1)})
            print(f"  iteration {it} ({'expert' if it == 0 else f'policy, expert mix {mix:.2f}'}) {scenario} {n}: "
                  f"{flown[-1]}", file=log, flush=True)
        loss = fit(head, data, epochs, seed + it)
        model.policy = head.eval()
        history.append({"iteration": it, "mix": mix, "samples": len(data), "loss": loss, "flown": flown})
        print(f"  iteration {it}: {len(data)} samples, loss {loss[0]:.3f} -> {loss[-1]:.3f}", file=log, flush=True)
    return head, history

