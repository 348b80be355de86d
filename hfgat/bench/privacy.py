"""``hfgat bench privacy``: the privacy-utility trade-off of layer-2 learning over many seeds.

``bench federated`` flies one seeded mission per configuration. There the learned head's
accuracy moves by a few points between configurations for reasons that have little to
do with privacy: one noise draw, and the closed loop (a risk head that makes UAVs avoid
erases its own positives: a run can end without a single near miss). This study keeps
the learning and drops the rest, so that each configuration can be repeated over seeds:

- data: the shipped model's penultimate features z of every layer-1 window of world-
  simulated missions, labelled by the world's ground truth (a neighbour within 3 m within
  3 s), each UAV with its own windows; a second mission of another seed is held out;
- each UAV of a region releases, ``releases`` times, the closed-form gradient of the
  federated head on a batch of its own windows, clipped and noised at the configured
  epsilon by the same code as the UAV processes (``privatize_update``, RDP accountant);
- the regional servers are the real Algorithm 1 (``RegionalAggregator``: anomaly score,
  persistence test, trimmed mean over 2f + 1, eta);
- each final model is scored on the held-out mission: balanced accuracy of the risk at
  0.8 and AUC.

In one process and without the network: it measures learning under the DP noise, not
the swarm. Results: NAME.json and NAME.png (accuracy against epsilon, one line per
start and eta, mean and range over the seeds).
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from fedmath.aggregate import epsilon_adaptive
from fedmath.privacy import Accountant, clip as clip_norm, privatize_update, release_sigma
from regional_server.algorithm1 import RegionalAggregator

from ..figures import pyplot
from ..progress import ProgressBar
from .harness import save_json

ADAPTIVE_THREAT = 0.15
"""the threat score of a clean region in the mission runs (0.14-0.19 in bench federated):
epsilon_adaptive at it is the adaptive row"""


def features(scenario: str, uavs: int, duration: float, seed: int, model) -> dict:
    """z (m, h), labels (m,) and the owning UAV (m,) of every layer-1 window of one mission."""
    import torch

    from ..training import batches, generate

    samples, labels = generate(scenario, uavs, duration, {}, seed, 1)["l1"]
    offsets = np.cumsum([0] + [len(s[2]) for s in samples])
    zs, ys, us = [], [], []
    with torch.inference_mode():
        for b0 in range(0, len(samples), 512):
            idx = range(b0, min(b0 + 512, len(samples)))
            sub = [samples[q] for q in idx]
            lab = np.concatenate([labels[offsets[q]:offsets[q + 1]] for q in idx])
            for feats, own, mask, y in batches(sub, lab, 512, None):
                z, _, _ = model.local.penultimate(feats, own, mask)
                zs.append(z[mask].numpy().astype(np.float64))
                ys.append(y[mask].numpy().astype(np.float64))
            us.append(np.concatenate([np.full(len(samples[q][2]), samples[q][1]) for q in idx]))
    return {"z": np.concatenate(zs), "y": np.concatenate(ys), "uav": np.concatenate(us)}


def score(theta: np.ndarray, data: dict) -> dict:
    """Balanced accuracy at 0.8 and AUC of the head theta = (w, b) on ``data``."""
    from ..metrics import auc, precision_recall

    logit = data["z"] @ theta[:-1] + theta[-1]
    risk = 1.0 / (1.0 + np.exp(-np.clip(logit, -60.0, 60.0)))
    pr = precision_recall(data["y"], risk, 0.8)
    return {"balanced_accuracy": pr["balanced_accuracy"], "auc": auc(data["y"], risk)}


def simulate(theta0: np.ndarray, train: dict, eps: float | None, eta: float, seed: int, regions: int = 2,
             releases: int = 20, batch: int = 160, clip: float = 0.1, delta: float = 1e-5,
             pos_weight: float = 1.0) -> dict:
    """One federated mission of the study: every UAV of ``train`` releases ``releases``
    noised updates to its region's Algorithm 1; the regions' final heads. Algorithm 1 runs
    here without the servers' trust region (``fedmath.aggregate.TRUST_RADIUS``): the study
    measures what the noise itself does to the head."""
    from agents.federated import head_gradient

    rng = np.random.default_rng(seed)
    uavs = np.unique(train["uav"])
    rows = {int(u): np.flatnonzero(train["uav"] == u) for u in uavs}
    region_of = {int(u): i % regions for i, u in enumerate(rng.permutation(uavs))}
    size = [sum(1 for r in region_of.values() if r == g) for g in range(regions)]
    aggs = [RegionalAggregator(theta0.copy(), size[g], eta=eta) for g in range(regions)]
    accts = {u: Accountant(delta=delta) for u in rows}
    rejected = 0
    for _ in range(releases):
        for u in rng.permutation(list(rows)):
            u = int(u)
            agg = aggs[region_of[u]]
            idx = rng.choice(rows[u], size=min(batch, len(rows[u])), replace=False)
            z, y = train["z"][idx], train["y"][idx]
            g = head_gradient(z, z @ agg.theta[:-1] + agg.theta[-1], y, pos_weight)
            out = clip_norm(g, clip) if eps is None else privatize_update(g, clip, eps, delta, rng, accts[u])
            if not agg.submit(u, agg.version, out, release_sigma(eps, clip, delta)).accepted:
                rejected += 1
    spent = [a.epsilon for a in accts.values()]
    return {"thetas": [a.theta for a in aggs], "versions": [a.version for a in aggs],
            "rejected_share": rejected / (releases * len(rows)), "epsilon_spent": float(np.mean(spent))}


def _summary(values: list[float]) -> dict:
    v = np.asarray([x for x in values if x is not None], dtype=float)
    if not len(v):
        return {"mean": None, "sd": None, "min": None, "max": None, "n": 0}
    return {"mean": round(float(v.mean()), 4), "sd": round(float(v.std()), 4), "min": round(float(v.min()), 4),
            "max": round(float(v.max()), 4), "n": int(len(v))}


OBJECTIVES = ("bce", "balanced", "balanced-at-0.8")
"""bce: plain BCE, as the shipped head was trained; balanced: the positives weighted
(1 - p) / p for the training base rate p (the missions' default, 61): the weighted loss's
optimum is q = w pi / (w pi + 1 - pi) for a near-miss probability pi, so this weight puts
the balanced accuracy's Bayes decision (pi >= p) at q = 0.5, and at 0.8 it decides for
pi >= about 4p; balanced-at-0.8: 4 (1 - p) / p, which puts pi = p at q = 0.8, where the
risk is scored"""


def objective_weight(objective: str, base_rate: float) -> float:
    """the positives' weight of an objective for a training base rate"""
    odds = (1.0 - base_rate) / base_rate
    return {"bce": 1.0, "balanced": odds, "balanced-at-0.8": 4.0 * odds}[objective]


def privacy(out_dir: str, seeds: int = 8, etas: tuple[float, ...] = (0.02, 0.2), uavs: int = 50,
            duration: float = 40.0, scenario: str = "crossing", releases: int = 20, name: str = "privacy",
            objective: str = "bce") -> dict:
    from agents.agent import DEFAULT_CHECKPOINT
    from agents.tgat import HFGATModel

    t0 = time.monotonic()
    model, _ = HFGATModel.load(DEFAULT_CHECKPOINT)
    print(f"bench privacy: features of two {scenario} missions ({uavs} UAVs, {duration:.0f} s) ...", file=sys.stderr,
          flush=True)
    train = features(scenario, uavs, duration, 11, model)
    held = features(scenario, uavs, duration, 12, model)
    head = model.local.head[-1]
    shipped = np.concatenate([head.weight.detach().numpy().ravel(), head.bias.detach().numpy().ravel()]).astype(np.float64)
    base_rate = float(train["y"].mean())
    pos_weight = objective_weight(objective, base_rate)
    cold = np.zeros_like(shipped)
    cold[-1] = math.log(base_rate / (1.0 - base_rate))      # constant risk at the base rate
    starts = {"shipped": shipped, "cold": cold}
    eps_adaptive = epsilon_adaptive(ADAPTIVE_THREAT)
    levels = [("static 0.1", 0.1), ("static 0.25", 0.25), ("static 0.5", 0.5), ("adaptive", eps_adaptive),
              ("static 1.0", 1.0), ("no DP", None)]
    rows = []
    total = len(starts) * len(etas) * len(levels) * seeds
    done = 0
    bar = ProgressBar(total, unit="missions")
    for start, theta0 in starts.items():
        for eta in etas:
            for label, eps in levels:
                runs = []
                for s in range(seeds):
                    r = simulate(theta0, train, eps, eta, 1000 * s + 7, releases=releases, pos_weight=pos_weight)
                    scores = [score(th, held) for th in r["thetas"]]
                    runs.append({"seed": s, "balanced_accuracy": float(np.mean([x["balanced_accuracy"] for x in scores])),
                                 "auc": float(np.mean([x["auc"] for x in scores])),
                                 "rejected_share": r["rejected_share"], "epsilon_spent": r["epsilon_spent"],
                                 "model_versions": r["versions"]})
                    done += 1
                    bar.update(done, f"{start} head, eta {eta}, {label}")
                rows.append({"start": start, "eta": eta, "dp": label, "epsilon_per_release": eps,
                             "balanced_accuracy": _summary([x["balanced_accuracy"] for x in runs]),
                             "auc": _summary([x["auc"] for x in runs]),
                             "epsilon_spent_per_uav": round(runs[0]["epsilon_spent"], 3) if eps is not None else None,
                             "rejected_share": _summary([x["rejected_share"] for x in runs]), "runs": runs})
    bar.close()
    doc = {"benchmark": "privacy", "objective": objective, "pos_weight": round(pos_weight, 3),
           "scenario": scenario, "uavs": uavs, "duration_s": duration, "releases_per_uav": releases,
           "seeds": seeds, "clip": 0.1, "delta": 1e-5, "adaptive_epsilon": round(eps_adaptive, 4),
           "adaptive_threat": ADAPTIVE_THREAT, "windows": {"train": int(len(train["y"])), "held_out": int(len(held["y"]))},
           "positives": {"train": int(train["y"].sum()), "held_out": int(held["y"].sum())},
           "start_scores": {k: score(v, held) for k, v in starts.items()},
           "accuracy_basis": "held-out mission (another seed), layer-1 risk at 0.8 against the world's ground truth; "
                             "mean of the 2 regions' final heads, then mean and spread over the seeds",
           "rows": rows, "wall_s": round(time.monotonic() - t0, 1)}
    doc["targets"] = _targets(rows)
    out = Path(out_dir)
    path = save_json(doc, out, name)
    _figure(doc, out / f"{name}.png")
    for r in rows:
        ba = r["balanced_accuracy"]
        print(f"{r['start']:8s} eta {r['eta']:<5} {r['dp']:12s} BA {ba['mean']:.3f} +- {ba['sd']:.3f} "
              f"[{ba['min']:.3f}, {ba['max']:.3f}]  AUC {r['auc']['mean']:.3f}  eps spent {r['epsilon_spent_per_uav']}")
    print(json.dumps(doc["targets"], indent=1))
    print(f"wrote {path} and {out / f'{name}.png'}")
    return doc


def _targets(rows: list[dict]) -> dict:
    """The issue's low-threat targets on the seed means, per start and eta: adaptive at
    most 2 points below static 1.0, at least 12 points above static 0.1."""
    out = {}
    keys = sorted({(r["start"], r["eta"]) for r in rows})
    for start, eta in keys:
        by = {r["dp"]: r["balanced_accuracy"]["mean"] for r in rows if r["start"] == start and r["eta"] == eta}
        tag = f"{start}_eta_{eta}"
        out[f"{tag}_adaptive_at_most_2_points_below_static_1.0"] = bool(by["adaptive"] >= by["static 1.0"] - 0.02)
        out[f"{tag}_adaptive_at_least_12_points_above_static_0.1"] = bool(by["adaptive"] - by["static 0.1"] >= 0.12)
    return out


def _figure(doc: dict, path: Path) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for k, (start, eta) in enumerate(sorted({(r["start"], r["eta"]) for r in doc["rows"]})):
        rows = [r for r in doc["rows"] if r["start"] == start and r["eta"] == eta and r["epsilon_per_release"]]
        x = [r["epsilon_per_release"] for r in rows]
        for a, metric in zip(ax, ("balanced_accuracy", "auc")):
            m = np.asarray([r[metric]["mean"] for r in rows])
            spread = [m - [r[metric]["min"] for r in rows], np.asarray([r[metric]["max"] for r in rows]) - m]
            line = a.errorbar(np.asarray(x) * (1 + 0.03 * k), m, yerr=spread, fmt="o-", capsize=3,
                              label=f"{start} head, eta {eta}")
            nodp = [r for r in doc["rows"] if r["start"] == start and r["eta"] == eta and r["dp"] == "no DP"][0]
            a.axhline(nodp[metric]["mean"], color=line[0].get_color(), lw=0.8, ls=":")
    for a, metric in zip(ax, ("balanced accuracy at 0.8", "AUC")):
        a.set(xscale="log", xlabel="epsilon per release", ylabel=f"held-out {metric}")
        a.axvline(doc["adaptive_epsilon"], color="grey", lw=0.8, ls="--")
        a.legend(fontsize=7)
    ax[0].set_title(f"mean and range over {doc['seeds']} seeds; dotted: no DP; dashed: adaptive epsilon "
                    f"(threat {doc['adaptive_threat']})",
                    fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
