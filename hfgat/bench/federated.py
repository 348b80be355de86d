"""``hfgat bench federated``: layer-2 learning under attack (each gradient attack, trimmed
mean beside FedAvg), the false-position attack, static against adaptive DP, scored on a
held-out mission; and ``hfgat bench aggregate``: the trimmed mean's speed."""

from __future__ import annotations

import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np

from agents.features import EXPERIENCE, POS_WEIGHT
from fedmath import trim_kernel
from fedmath.aggregate import byzantine_bound, trimmed_mean

from ..errors import ConfigError
from ..figures import pyplot
from ..metrics import balanced_accuracy
from ..run_options import RunOptions
from .harness import fly, mean_of, save_json
from .privacy import features, score


def federated(out_dir: str, n: int = 50, f: int = 15, duration: float = 40.0, seed: int = 1,
              attacks_: tuple[str, ...] = ("signflip", "scale", "gaussian", "labelflip", "alie", "ipm"),
              scenario: str = "crossing", name: str = "federated-crossing", server_lr: float = 0.2, extras: bool = True,
              summarize_only: bool = False, privacy_seeds: tuple[int, ...] = (1, 2, 3),
              attack_seeds: tuple[int, ...] = (1,), resume: bool = False, fl_pos_weight: float = POS_WEIGHT,
              fl_experience: int = EXPERIENCE) -> dict:
    """Layer-2 learning under attack: for each gradient attack with f of n UAVs Byzantine,
    trimmed mean (the paper) and FedAvg side by side; the clean run; the false-position
    attack; static epsilon 0.1 and 1.0 beside adaptive over ``privacy_seeds`` missions;
    and the trimmed mean's speed on 50 updates of 100 000 parameters. Real multi-process
    runs (lockstep), kept under NAME-runs/; ``summarize_only`` rebuilds NAME.json from
    them (after a change of the metrics) without running anything, ``resume`` runs only
    the missions that have no results there yet. With several ``attack_seeds`` the
    trimmed-mean run of each attack is repeated (FedAvg stays at the first seed) and the
    attack targets compare its mean with the mean of the clean runs of those seeds.

    Model accuracy is measured twice. Held out (the targets): each region's final model
    scored on the windows of another mission (seed 90001, flown by the geometric
    controller, labelled by the world's ground truth), as federated learning is judged on
    a test set. In run: the risk the UAVs predicted during the run against what then
    happened; that one is entangled with the closed loop (a model that makes UAVs avoid
    erases its own positives: a run can end without a near miss and score its negatives
    only), and is reported beside it."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs_dir = out / f"{name}-runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    held = _held_out_set(runs_dir / "held-out.npz", scenario, n, duration)

    def one(tag, run_seed=seed, **kw):
        path = runs_dir / tag / "results.json"
        if resume and path.exists():
            return _federated_row(tag, json.loads(path.read_text()), held)
        if summarize_only:
            if not path.exists():
                raise ConfigError(f"bench federated --summarize-only: no {path} (run the benchmark first)")
            return _federated_row(tag, json.loads(path.read_text()), held)
        print(f"bench federated: {tag} ...", file=sys.stderr, flush=True)
        res = fly(RunOptions(scenario, n, duration, run_seed, "lockstep", True, str(runs_dir / tag), quiet=True,
                                  figures=False, server_lr=server_lr, fl_pos_weight=fl_pos_weight,
                                  fl_experience=fl_experience, **kw))
        return _federated_row(tag, res, held)

    def tagged(base, s):
        return base if s == seed else f"{base}-s{s}"

    clean = one("clean")
    cleans = {s: clean if s == seed else one(tagged("clean", s), run_seed=s) for s in attack_seeds}
    rows = []
    for a in attacks_:
        for agg in ("trimmed-mean", "fedavg"):
            base = one(f"{a}-{agg}", byzantine=f, attack=a, aggregation=agg)
            row = {"attack": a, "aggregation": agg, **base}
            if agg == "trimmed-mean" and len(attack_seeds) > 1:
                runs = [base if s == seed else one(tagged(f"{a}-{agg}", s), run_seed=s, byzantine=f, attack=a,
                                                    aggregation=agg) for s in attack_seeds]
                row["seeds"] = {"seeds": list(attack_seeds), "runs": runs, "means": _means(runs),
                                "clean_means": _means([cleans[s] for s in attack_seeds]),
                                "collision_rate_max": max(r["collision_rate"] for r in runs)}
            rows.append(row)
    fp = one("false-position", byzantine=f, attack="false-position") if extras else None
    privacy = None
    if extras:
        def level(label, dp):
            runs = []
            for s in privacy_seeds:
                if dp is None:
                    runs.append(cleans[s] if s in cleans else one(tagged("clean", s), run_seed=s))
                else:
                    runs.append(one(f"static-{dp}" + ("" if s == seed else f"-s{s}"), run_seed=s, dp=f"static:{dp}"))
            return {"dp": label, "runs": runs, "means": _means(runs)}

        privacy = {"seeds": list(privacy_seeds), "adaptive": level("adaptive", None),
                   "static 0.1": level("static 0.1", "0.1"), "static 1.0": level("static 1.0", "1.0")}
    previous = out / f"{name}.json"
    if summarize_only and previous.exists() and "trimmed_mean_speed" in (old := json.loads(previous.read_text())):
        speed = old["trimmed_mean_speed"]      # as measured when the runs were made
    else:
        speed = aggregation_speed()
    doc = {"benchmark": "federated",
           "accuracy_basis": {
               "held_out_balanced_accuracy": "each region's final model on a held-out mission (another seed, geometric "
                                             "controller, the world's ground truth), risk at 0.8, mean over regions; "
                                             "the targets",
               "balanced_accuracy": "in run: the layer-1 risk the UAVs predicted against what then happened, at 0.8 "
                                    "(a run without a near miss: the negatives' recall); closed-loop, beside it"},
           "held_out_windows": int(len(held["y"])), "held_out_positives": int(held["y"].sum()),
           "uavs": n, "byzantine": f, "duration_s": duration, "seed": seed, "attack_seeds": list(attack_seeds),
           "server_lr": server_lr, "fl_pos_weight": fl_pos_weight, "fl_experience": fl_experience,
           "scenario": scenario, "clean_adaptive": clean, "attacks": rows, "false_position": fp,
           "privacy": privacy,
           "static_dp": {k: privacy[f"static {k}"]["runs"][privacy_seeds.index(seed)] for k in ("0.1", "1.0")}
           if privacy and seed in privacy_seeds else None,
           "trimmed_mean_50x100k_ms": speed["trimmed_mean_ms"]["compiled"], "trimmed_mean_speed": speed}
    doc["targets"] = _federated_targets(doc, "held_out_balanced_accuracy")
    doc["targets_in_run"] = _federated_targets(doc, "balanced_accuracy")
    save_json(doc, out, name)
    _federated_figure(doc, out / f"{name}.png")
    print(json.dumps({k: v for k, v in doc.items() if k not in ("attacks", "privacy")}, indent=1))
    for r in rows:
        print(r["attack"], r["aggregation"], "held-out BA", r["held_out_balanced_accuracy"], "in-run BA",
              r["balanced_accuracy"], "collisions", r["collision_rate"], "rejected byz/honest",
              r["byzantine_rejection_rate"], r["honest_rejection_rate"])
    if privacy:
        for k in ("adaptive", "static 1.0", "static 0.1"):
            p = privacy[k]
            print(k, "held-out BA", p["means"]["held_out_balanced_accuracy"], "in-run BA",
                  p["means"]["balanced_accuracy"], "epsilon spent", p["means"]["epsilon_spent_mean"])
    return doc


def _means(rows: list[dict]) -> dict:
    """Means over runs (of several seeds) of the accuracy and privacy figures."""
    return {k: mean_of([r[k] for r in rows]) for k in
            ("held_out_balanced_accuracy", "balanced_accuracy", "held_out_auc", "epsilon_spent_mean")}


def _held_out_set(path: Path, scenario: str, n: int, duration: float, seed: int = 90_001) -> dict:
    """The held-out windows of bench federated: the shipped model's penultimate features
    of every layer-1 window of one mission and the world's labels (cached in ``path``,
    keyed by the checkpoint's hash)."""
    from agents.agent import DEFAULT_CHECKPOINT
    from agents.tgat import HFGATModel

    digest = hashlib.sha256(Path(DEFAULT_CHECKPOINT).read_bytes()).hexdigest()
    key = f"{digest}|{scenario}|{n}|{duration}|{seed}"
    if path.exists():
        d = np.load(path)
        if str(d["key"]) == key:
            return {"z": d["z"].astype(np.float64), "y": d["y"].astype(np.float64), "uav": d["uav"]}
    print(f"bench federated: held-out set ({scenario}, {n} UAVs, {duration:.0f} s, seed {seed}) ...", file=sys.stderr,
          flush=True)
    model, _ = HFGATModel.load(DEFAULT_CHECKPOINT)
    d = features(scenario, n, duration, seed, model)
    np.savez_compressed(path, z=d["z"].astype(np.float32), y=d["y"].astype(np.uint8), uav=d["uav"].astype(np.int32),
                        key=np.array(key))
    return d


def _federated_targets(doc: dict, basis: str) -> dict:
    """The issue's targets on one accuracy basis, each True/False (None where a run is
    missing). "Within k points" is read as "at most k points worse": an attacked run
    that scores better than the clean one has not been harmed. The privacy targets
    compare the means over the privacy seeds."""
    def close(row, points):
        if "seeds" in row:     # the means over the attack seeds, against the clean runs' mean
            b, clean = row["seeds"]["means"][basis], row["seeds"]["clean_means"][basis]
            coll = row["seeds"]["collision_rate_max"]
        else:
            b, clean, coll = row[basis], doc["clean_adaptive"][basis], row["collision_rate"]
        return None if b is None or clean is None else bool(b >= clean - points / 100.0 and coll <= 0.02)

    out = {f"{r['attack']}_trimmed_mean_at_most_5_points_below_clean_and_collisions_at_most_2_percent":
           close(r, 5) for r in doc["attacks"] if r["aggregation"] == "trimmed-mean"}
    fp, pv = doc.get("false_position"), doc.get("privacy")
    out["false_position_honest_collisions_at_most_2_percent"] = None if fp is None else fp["honest_collision_rate"] <= 0.02
    if pv:
        ad, s10, s01 = (pv[k]["means"][basis] for k in ("adaptive", "static 1.0", "static 0.1"))
        ok = None not in (ad, s10, s01)
        out["adaptive_at_most_2_points_below_static_1.0"] = bool(ad >= s10 - 0.02) if ok else None
        out["adaptive_at_least_12_points_above_static_0.1"] = bool(ad - s01 >= 0.12) if ok else None
    out["trimmed_mean_50x100k_at_most_5_ms"] = doc["trimmed_mean_50x100k_ms"]["median"] <= 5.0
    return out


def _federated_row(tag: str, res: dict, held: dict | None = None) -> dict:
    """One run of bench federated: safety, accuracy of the layer-1 risk (held out: the
    regions' final models on ``held``; in run: recomputed from the run's confusion
    counts, so a summary follows the current metric), detection, privacy."""
    ra = res.get("risk_accuracy") or {}
    fl = res.get("federated") or {}
    det = fl.get("detection", {})
    honest = [u for u in res["uavs"] if u["id"] not in set(fl.get("byzantine_uavs", []))]
    counts = [ra.get(k, 0) for k in ("tp", "fp", "fn", "tn")]
    tp, fp, fn, tn = counts
    thetas = [np.asarray(r["theta"], dtype=np.float64) for r in fl.get("regions", []) if r.get("theta")]
    scores = [score(t, held) for t in thetas] if held is not None and thetas else []
    return {"run": tag, "seed": res.get("seed"), "collision_rate": res["collision_rate"],
            "success_rate": res["success_rate"],
            "honest_collision_rate": round(sum(u["collided"] for u in honest) / max(len(honest), 1), 4),
            "held_out_balanced_accuracy": mean_of([x["balanced_accuracy"] for x in scores]),
            "held_out_auc": mean_of([x["auc"] for x in scores]),
            "balanced_accuracy": balanced_accuracy(*counts), "auc": ra.get("auc"),
            "near_misses": tp + fn, "false_positive_rate": round(fp / (fp + tn), 4) if fp + tn else None,
            "reflexive_share": res.get("reflexive_share"),
            "byzantine_rejection_rate": det.get("byzantine_rejection_rate"),
            "honest_rejection_rate": det.get("honest_rejection_rate"),
            "byzantine_rejected_persistent": det.get("byz_rej_persistent"),
            "byzantine_rejected_repeat": det.get("byz_rej_repeat"),
            "honest_rejected_repeat": det.get("hon_rej_repeat"),
            "epsilon_spent_mean": (fl.get("epsilon_spent") or {}).get("mean"),
            "epsilon_spent_max": (fl.get("epsilon_spent") or {}).get("max"),
            "model_versions": [r["model_version"] for r in fl.get("regions", [])],
            "threat_last": [r["threat"][-1]["theta"] if r["threat"] else None for r in fl.get("regions", [])]}


def _timed(fn, reps: int) -> dict:
    fn()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return {"median": round(float(np.median(times)), 3), "p95": round(float(np.percentile(times, 95)), 3),
            "max": round(float(np.max(times)), 3)}


def aggregation_speed(n: int = 50, d: int = 100_000, reps: int = 50, out_dir: str | None = None) -> dict:
    """Trimmed mean of n float32 updates of d parameters (f = (n - 1) // 3): the compiled
    kernel and the numpy sort side by side in one process (compare the ratio: this
    machine is shared), FedAvg's plain mean as the floor, the kernel's one-off compile."""
    import numba

    f = byzantine_bound(n)
    g = np.random.default_rng(0).normal(size=(n, d)).astype(np.float32)
    t0 = time.perf_counter()
    trim_kernel.trimmed_mean_compiled(g, f)
    compile_s = time.perf_counter() - t0
    err = float(np.abs(trimmed_mean(g, f, finite=True) - trimmed_mean(g.astype(np.float64), f)).max())
    doc = {"benchmark": "aggregate", "n": n, "d": d, "f": f, "dtype": "float32", "reps": reps,
           "threads": numba.get_num_threads(), "compile_s": round(compile_s, 2), "max_abs_error_vs_float64": err,
           "trimmed_mean_ms": {"compiled": _timed(lambda: trimmed_mean(g, f, finite=True), reps),
                               "numpy_sort": _timed(lambda: trimmed_mean(g, f), reps)},
           "fedavg_mean_ms": _timed(lambda: g.mean(axis=0), reps)}
    tm = doc["trimmed_mean_ms"]
    doc["speedup_median"] = round(tm["numpy_sort"]["median"] / tm["compiled"]["median"], 2)
    doc["targets"] = {"trimmed_mean_50x100k_ms_median": tm["compiled"]["median"], "target_ms": 5.0,
                      "met": tm["compiled"]["median"] <= 5.0}
    if out_dir:
        path = save_json(doc, Path(out_dir), "aggregate")
        print(json.dumps(doc, indent=1))
        print(f"wrote {path}")
    return doc


def _federated_figure(doc: dict, path: Path) -> None:
    """Held-out balanced accuracy and Byzantine / honest rejection per attack, trimmed
    mean beside FedAvg, with the clean run as a line; adaptive against static epsilon
    over the privacy seeds."""
    plt = pyplot()
    rows = doc["attacks"]
    attacks = sorted({r["attack"] for r in rows}, key=[r["attack"] for r in rows].index)
    fig, ax = plt.subplots(1, 3, figsize=(15, 3.8), gridspec_kw={"width_ratios": [3, 3, 1.6]})
    for k, agg in enumerate(("trimmed-mean", "fedavg")):
        xs = [i + 0.4 * k - 0.2 for i in range(len(attacks))]

        def col(key):
            # the mean over the seeds where the attack was repeated (what the targets judge)
            return [next(((r["seeds"]["means"][key] if key in r.get("seeds", {}).get("means", {}) else r[key]) or 0
                          for r in rows if r["attack"] == a and r["aggregation"] == agg), 0) for a in attacks]

        ax[0].bar(xs, col("held_out_balanced_accuracy"), 0.4, label=agg + (" (mean of seeds)" if k == 0 else ""))
        for x, a in zip(xs, attacks):
            r = next((r for r in rows if r["attack"] == a and r["aggregation"] == agg and r.get("seeds")), None)
            if r:
                vals = [v["held_out_balanced_accuracy"] for v in r["seeds"]["runs"]]
                ax[0].plot([x] * len(vals), vals, "o", color="0.3", ms=2.5)
        ax[0].plot(xs, col("balanced_accuracy"), "kx", ms=5, label="in run" if k == 0 else None)
        ax[1].bar(xs, col("byzantine_rejection_rate"), 0.4, label=f"{agg}: Byzantine rejected")
        ax[1].plot(xs, col("honest_rejection_rate"), "k_", ms=14, label="honest rejected" if k == 0 else None)
    pv = doc.get("privacy")
    clean = (pv["adaptive"]["means"]["held_out_balanced_accuracy"] if pv
             else doc["clean_adaptive"]["held_out_balanced_accuracy"])
    if clean is not None:
        ax[0].axhline(clean, color="k", lw=0.8, ls="--", label="clean runs" if pv else "clean run")
    for a in ax[:2]:
        a.set_xticks(range(len(attacks)), attacks, fontsize=8)
    ax[0].set(ylabel="held-out balanced accuracy at 0.8", ylim=(0, 1),
              title=f"{doc['uavs']} UAVs, {doc['byzantine']} Byzantine ({doc['scenario']}, eta {doc['server_lr']})")
    ax[1].set(ylabel="share of updates rejected", ylim=(0, 1.05), title="detection")
    if pv:
        levels = ("adaptive", "static 1.0", "static 0.1")
        for i, k in enumerate(levels):
            vals = [r["held_out_balanced_accuracy"] for r in pv[k]["runs"] if r["held_out_balanced_accuracy"] is not None]
            ax[2].bar(i, pv[k]["means"]["held_out_balanced_accuracy"] or 0, 0.6, color="tab:blue" if i == 0 else "tab:gray")
            ax[2].plot([i] * len(vals), vals, "ko", ms=3)
        ax[2].set_xticks(range(len(levels)), levels, fontsize=8)
        ax[2].set(ylim=(0, 1), title=f"no attack, seeds {_seed_list(pv['seeds'])}")
    for a in ax[:2]:
        if rows:
            a.legend(fontsize=7)
        else:                           # a privacy-only benchmark (--attacks "")
            a.clear()
            a.axis("off")
    if not rows:
        ax[0].text(0.5, 0.5, "no attack runs (--attacks \"\")", ha="center", va="center", transform=ax[0].transAxes)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _seed_list(seeds) -> str:
    """Seeds for a title: runs of consecutive ones as ranges (1-15, 20)."""
    out, run = [], []
    for s in sorted(seeds):
        if run and s != run[-1] + 1:
            out.append(run)
            run = []
        run.append(s)
    if run:
        out.append(run)
    return ", ".join(f"{r[0]}-{r[-1]}" if len(r) > 2 else ", ".join(map(str, r)) for r in out)
