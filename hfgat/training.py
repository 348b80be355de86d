"""``hfgat train``: generate data from the world's dynamics and scenarios in one process
(the world core and in-process agents, no swarm), train both T-GAT layers, write the
checkpoint that ships with the package, a metrics JSON and a learning-curve PNG.

Inputs are exactly what a deployed agent computes from its own observations (its track
table of sensed and radio-reported neighbours, with the broadcast privacy noise); labels
are the world's ground truth: did neighbour j come within the safety radius of i within
the horizon? Some UAVs of each run fly goal-seeking only, so that conflicts occur.
Reproducible from the seed.
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from agents.agent import Agent, AgentConfig
from agents.controller import ControllerParams
from agents.hierarchy import k_regional, select_local, select_regional
from hfgat.metrics import (REGIONAL_HORIZON_S, REGIONAL_RADIUS_M, RISK_HORIZON_S, RISK_RADIUS_M, auc,
                           precision_recall, truth_labels)
from agents.tgat import HFGATModel, TGATConfig
from agents.features import own_features

LOCAL = TGATConfig(radius=RISK_RADIUS_M, horizon=RISK_HORIZON_S)
REGIONAL = TGATConfig(radius=REGIONAL_RADIUS_M, horizon=REGIONAL_HORIZON_S)


@dataclass(frozen=True)
class Budget:
    runs: tuple[tuple[str, int, float, dict], ...]
    """(scenario, uavs, duration, params overrides) per training run"""
    heldout: tuple[tuple[str, int, float, dict], ...]
    epochs: int = 8
    every: int = 2
    """keep every n-th tick as a sample"""
    seeds_per_run: int = 1
    policy_runs: tuple[tuple[str, int, float, dict], ...] = ()
    """(scenario, uavs, duration, params) per DAgger rollout of the policy head (issue 21;
    none: a checkpoint without one, whose UAVs avoid with the geometric controller)"""
    policy_iterations: int = 0
    policy_epochs: int = 0


BUDGETS = {
    "tiny": Budget(runs=(("swap", 8, 6.0, {}),), heldout=(("crossing", 8, 6.0, {}),), epochs=1, every=3,
                   policy_runs=(("swap", 6, 6.0, {}),), policy_iterations=2, policy_epochs=1),
    "default": Budget(
        runs=(("swap", 20, 25.0, {}), ("swap", 30, 30.0, {"shape": "sphere"}), ("crossing", 24, 30.0, {}),
              ("urban", 40, 60.0, {"size": 400.0, "min_trip": 150.0, "buildings": 6}), ("swap", 40, 35.0, {})),
        heldout=(("crossing", 30, 30.0, {"flows": 3}), ("swap", 24, 25.0, {"shape": "sphere"}),
                 ("urban", 40, 50.0, {"size": 400.0, "min_trip": 150.0, "buildings": 6})),
        epochs=10, every=2, seeds_per_run=2,
        policy_runs=(("swap", 30, 30.0, {}), ("crossing", 30, 35.0, {})), policy_iterations=3, policy_epochs=3),
}


def generate(scenario: str, n: int, duration: float, params: dict, seed: int, every: int, progress=None) -> dict:
    """Fly one mission in-process and return samples of both layers with labels."""
    from sim_world import spec as world_spec
    from sim_world.world import World

    spec = world_spec.load(scenario, {"uavs": n, "duration": duration, "seed": seed, "params": params})
    spec = replace(spec, world=replace(spec.world, stop_when_done=False))
    w = World(spec)
    rng = np.random.default_rng([seed, 77])
    cp = ControllerParams(cruise_speed=w.sc.cruise_speed, v_max=spec.dynamics.v_max, planar=w.sc.planar)
    boxes = tuple(map(tuple, w.sc.boxes))
    goal_only = rng.random(n) < 0.3
    agents = [Agent(AgentConfig(run="train", uav=i, connect=(), seed=seed, boxes=boxes, controller=cp,
                                       avoid=not goal_only[i], stack="geometric", n_uavs=n)) for i in range(n)]
    k_reg = k_regional(n)
    rec = {"l1": [], "l2": []}
    while not w.done():
        for o in w.observations():
            a = agents[o.uav]
            w.apply_action(a.decide(o))
            if w.tick % every:
                continue
            ids, npos, nvel, _ = a.tracks.current(o.t)
            if not len(ids):
                continue
            pos, vel, goal = np.asarray(o.pos), np.asarray(o.vel), np.asarray(o.goal)
            gd = goal - pos
            own = own_features(vel, gd / max(np.linalg.norm(gd), 1e-9))
            dist = np.linalg.norm(npos - pos, axis=1)
            local = select_local(dist)
            if len(local):
                rec["l1"].append((w.tick, o.uav, ids[local], a.tracks.features(ids[local]), own))
            reg = select_regional(ids, npos, nvel, pos, vel, k_reg, a.coordinators)
            if len(reg):
                rec["l2"].append((w.tick, o.uav, ids[reg], a.tracks.features(ids[reg]), own))
        w.advance_tick()
        if progress:
            progress(w.t / spec.duration)
    traj = np.asarray(w.trajectory)
    dt = 1.0 / spec.world.decision_hz
    out = {}
    for layer, cfg in (("l1", LOCAL), ("l2", REGIONAL)):
        samples = rec[layer]
        k = np.concatenate([np.full(len(s[2]), s[0]) for s in samples]) if samples else np.zeros(0, int)
        i = np.concatenate([np.full(len(s[2]), s[1]) for s in samples]) if samples else np.zeros(0, int)
        j = np.concatenate([s[2] for s in samples]) if samples else np.zeros(0, int)
        labels = truth_labels(traj, k, i, j, int(round(cfg.horizon / dt)), cfg.radius)
        out[layer] = (samples, labels)
    return out


def batches(samples, labels, batch: int, rng: np.random.Generator | None):
    offsets = np.cumsum([0] + [len(s[2]) for s in samples])
    order = np.arange(len(samples)) if rng is None else rng.permutation(len(samples))
    T, F = samples[0][3].shape[1:]
    for b in range(0, len(order), batch):
        idx = order[b:b + batch]
        N = max(len(samples[q][2]) for q in idx)
        feats = np.zeros((len(idx), N, T, F), dtype=np.float32)
        mask = np.zeros((len(idx), N), dtype=bool)
        y = np.zeros((len(idx), N), dtype=np.float32)
        own = np.stack([samples[q][4] for q in idx])
        for r, q in enumerate(idx):
            m = len(samples[q][2])
            feats[r, :m] = samples[q][3]
            mask[r, :m] = True
            y[r, :m] = labels[offsets[q]:offsets[q + 1]]
        yield torch.from_numpy(feats), torch.from_numpy(own), torch.from_numpy(mask), torch.from_numpy(y)


def evaluate(block, samples, labels) -> dict:
    scores = []
    with torch.inference_mode():
        for feats, own, mask, _ in batches(samples, labels, 512, None):
            logit, _, _ = block(feats, own, mask)
            scores.append(torch.sigmoid(logit)[mask].numpy())
    s = np.concatenate(scores) if scores else np.zeros(0)
    pr = precision_recall(labels, s, 0.8)
    return {"auc": auc(labels, s), "n": int(len(labels)), "positives": int(labels.sum()), **pr}


def _fmt(x) -> str:
    return "n/a" if x is None else f"{x:.4f}"


def _bar(prefix: str):
    """A progress line that redraws only when the shown percentage changes."""
    last = [-1]
    tty = sys.stderr.isatty()

    def show(frac: float) -> None:
        pct = int(frac * 100)
        if pct == last[0] or (not tty and pct % 25 and pct != 100):
            return
        last[0] = pct
        end = "" if tty else "\n"
        print(f"{chr(13) if tty else ''}{prefix} [{'#' * int(frac * 30):<30}] {pct:3d}%", end=end, file=sys.stderr, flush=True)
    return show


def train(out_dir: str, budget_name: str = "default", seed: int = 0, checkpoint: str | None = None) -> dict:
    if budget_name not in BUDGETS:
        from hfgat.errors import ConfigError

        raise ConfigError(f"--budget: expected one of {', '.join(BUDGETS)} (got {budget_name!r})")
    budget = BUDGETS[budget_name]
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()

    def collect(runs, base_seed):
        data = {"l1": ([], []), "l2": ([], [])}
        for r, (sc, n, dur, params) in enumerate(runs):
            for s in range(budget.seeds_per_run):
                sd = base_seed + 1000 * r + s
                res = generate(sc, n, dur, params, sd, budget.every, _bar(f"data {sc:8s} n={n:3d} seed={sd:5d}"))
                print(file=sys.stderr)
                for layer in ("l1", "l2"):
                    data[layer][0].extend(res[layer][0])
                    data[layer][1].append(res[layer][1])
        return {k: (v[0], np.concatenate(v[1]) if v[1] else np.zeros(0, np.float32)) for k, v in data.items()}

    train_data = collect(budget.runs, 10_000 + seed)
    held = collect(budget.heldout, 90_000 + seed)
    model = HFGATModel(LOCAL, REGIONAL)
    curve = []
    for layer, block in (("l1", model.local), ("l2", model.regional)):
        samples, labels = train_data[layer]
        opt = torch.optim.Adam(block.parameters(), lr=3e-3)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(budget.epochs, 1))
        for ep in range(budget.epochs):
            block.train()
            losses = []
            nb = math.ceil(len(samples) / 256)
            show = _bar(f"train {layer} epoch {ep + 1}/{budget.epochs}")
            for b, (feats, own, mask, y) in enumerate(batches(samples, labels, 256, rng)):
                logit, _, _ = block(feats, own, mask)
                loss = torch.nn.functional.binary_cross_entropy_with_logits(logit[mask], y[mask])
                opt.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(block.parameters(), 1.0)
                opt.step()
                losses.append(float(loss.detach()))
                show((b + 1) / nb)
            sched.step()
            block.eval()
            ev = evaluate(block, *held[layer])
            curve.append({"layer": layer, "epoch": ep + 1, "train_loss": float(np.mean(losses)), **ev})
            print(f"  held-out AUC {_fmt(ev['auc'])}  precision@0.8 {_fmt(ev['precision'])}  "
                  f"recall@0.8 {_fmt(ev['recall'])}  ({ev['positives']} positives of {ev['n']})", file=sys.stderr)
    final = {layer: evaluate(block, *held[layer]) for layer, block in (("l1", model.local), ("l2", model.regional))}
    meta = {"seed": seed, "budget": budget_name, "heldout": final,
            "train_samples": {k: int(len(v[1])) for k, v in train_data.items()},
            "labels": {"l1": {"radius_m": LOCAL.radius, "horizon_s": LOCAL.horizon},
                       "l2": {"radius_m": REGIONAL.radius, "horizon_s": REGIONAL.horizon}},
            "wall_s": round(time.monotonic() - t0, 1)}
    if budget.policy_runs:
        from .imitation import dagger

        print("policy head: imitation of the expert (DAgger)", file=sys.stderr)
        head, meta["policy"] = dagger(model, budget.policy_runs, budget.policy_iterations, budget.policy_epochs, seed,
                                      every=budget.every)
        model.policy = head.eval()
    ck = Path(checkpoint) if checkpoint else out / "hfgat.pt"
    model.save(ck, meta)
    # its hash beside it: where it replaces the shipped one, runs still skip re-checking it
    ck.with_name(ck.name + ".sha256").write_text(f"{hashlib.sha256(ck.read_bytes()).hexdigest()}  {ck.name}\n")
    (out / "train_metrics.json").write_text(json.dumps({"meta": meta, "curve": curve}, indent=1))
    _curve_png(curve, out / "learning_curve.png")
    if meta.get("policy"):
        _policy_png(meta["policy"], out / "policy_curve.png")
    print(f"held-out risk AUC: layer 1 {_fmt(final['l1']['auc'])}, layer 2 {_fmt(final['l2']['auc'])}; "
          f"checkpoint {ck} ({ck.stat().st_size / 1024:.0f} KB)")
    return meta


def _curve_png(curve: list[dict], path: Path) -> None:
    from hfgat.figures import pyplot

    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    for layer, name in (("l1", "layer 1 (local)"), ("l2", "layer 2 (regional)")):
        rows = [c for c in curve if c["layer"] == layer]
        ax[0].plot([c["epoch"] for c in rows], [c["train_loss"] for c in rows], "o-", label=name)
        ax[1].plot([c["epoch"] for c in rows], [c["auc"] for c in rows], "o-", label=name)
    ax[0].set(xlabel="epoch", ylabel="training BCE loss", title="training loss")
    ax[1].set(xlabel="epoch", ylabel="held-out AUC", title="held-out risk AUC")
    ax[1].axhline(0.95, color="r", lw=0.8)
    for a in ax:
        a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _policy_png(history: list[dict], path: Path) -> None:
    """The DAgger iterations: the head's training loss per epoch, and how the flights that
    gathered each iteration's data went (the expert alone, then the policy mixed with it)."""
    from hfgat.figures import pyplot

    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    x = 0
    for h in history:
        ax[0].plot(range(x, x + len(h["loss"])), h["loss"], "o-", label=f"iteration {h['iteration']} ({h['samples']} samples)")
        x += len(h["loss"])
    ax[0].set(xlabel="epoch", ylabel="danger BCE + preference MSE", title="policy head: training loss")
    runs = sorted({(f["scenario"], f["uavs"]) for h in history for f in h["flown"]})
    for sc, n in runs:
        rows = [(h["iteration"], f) for h in history for f in h["flown"] if (f["scenario"], f["uavs"]) == (sc, n)]
        ax[1].plot([i for i, _ in rows], [f["collision_rate"] for _, f in rows], "o-", label=f"{sc} {n}: collisions")
        ax[1].plot([i for i, _ in rows], [f["success_rate"] for _, f in rows], "s--", label=f"{sc} {n}: success")
    ax[1].set(xlabel="DAgger iteration i (0: the expert; then the policy, the expert at 0.5^i)",
              ylabel="rate", title="the flights that gathered the data", xticks=[h["iteration"] for h in history])
    for a in ax:
        a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
