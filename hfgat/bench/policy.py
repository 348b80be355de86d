"""``hfgat bench policy``: the learned decision path against the geometric controller and
ORCA (issue 21), as real multi-process runs in lockstep: per cell (scenario, swarm size,
stack) the mean and standard error over seeds training never saw, of the collision rate,
the success rate and the mean time to goal. HF-GAT flies with the shield off (the model
alone) and, optionally, on. Without federated learning HF-GAT flies the shipped model as
trained; ``hfgat+fl`` runs Algorithm 1 during the mission, ``hfgat+fl+dp=MODE`` with
another privacy mode, and ``hfgat+fl+ATTACK/AGG`` with 30 % of the UAVs Byzantine running
ATTACK against the aggregation AGG. Missions above 30 UAVs are stretched with their
longer trips (``cell_duration``); after federated stacks ``hfgat bench probe`` reads what
learning left in each run's model. Each collision's warning time (``warnings_of``) says
whether any policy on that UAV could have known of it in time."""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..run_options import RunOptions
from ..metrics import mission_score
from ..stats import mean_se
from .harness import fly, provenance, write_results

STACKS = ("hfgat", "hfgat+shield", "geometric", "orca")
BYZANTINE_SHARE = 0.3
"""the share of the UAVs that attack in an ``hfgat+fl+ATTACK/AGG`` stack (issue 21's targets)"""


def parse_stack(stack: str) -> dict | None:
    """The run options of a stack name, or None if it is not one: ``hfgat``,
    ``hfgat+shield``, ``geometric``, ``orca``, ``hfgat+fl`` (federated learning on, clean,
    adaptive privacy), ``hfgat+fl+dp=MODE`` (clean, privacy ``static:EPS`` or ``off``) and
    ``hfgat+fl+ATTACK/AGG`` (an attack of agents.attacks.ATTACKS against an aggregation of
    regional_server.AGGREGATIONS); a federated stack may end in ``+trust=R``, its servers'
    trust radius (otherwise the aggregation's default)."""
    from agents.attacks import ATTACKS
    from fedmath.aggregate import AGGREGATIONS

    base, sep, radius = stack.partition("+trust=")
    if sep:
        try:
            r = float(radius)
        except ValueError:
            return None
        kw = parse_stack(base) if 0 <= r <= 100 else None
        return None if kw is None or not kw["fl"] else {**kw, "trust_radius": r}
    if stack in STACKS:
        return {"stack": stack.split("+")[0], "fl": False, "shield": stack.endswith("+shield")}
    if stack == "hfgat+fl":
        return {"stack": "hfgat", "fl": True, "shield": False}
    if stack.startswith("hfgat+fl+dp="):
        from fedmath.privacy import parse_dp

        try:
            parse_dp(stack.removeprefix("hfgat+fl+dp="))
        except ConfigError:
            return None
        return {"stack": "hfgat", "fl": True, "shield": False, "dp": stack.removeprefix("hfgat+fl+dp=")}
    attack, sep, agg = stack.removeprefix("hfgat+fl+").partition("/")
    if stack.startswith("hfgat+fl+") and sep and attack in ATTACKS and agg in AGGREGATIONS:
        return {"stack": "hfgat", "fl": True, "shield": False, "attack": attack, "aggregation": agg}
    return None


REFERENCE_UAVS = 30
"""the swarm size whose missions last the scenario's own duration (issue 21's first cells)"""


def cell_duration(scenario: str, n: int, seed: int) -> float:
    """A cell's mission length, s: the scenario's own duration up to REFERENCE_UAVS UAVs;
    beyond, stretched in proportion to the longest start-goal distance, so that a bigger
    swarm (a wider swap circle, longer crossing lanes) has the time per metre of trip that
    the 30-UAV cells have. (The files' fixed durations leave a 100-UAV swap's UAVs, 255 m
    from their goals at 6 m/s, no way to arrive in its 30 s.)"""
    from sim_world import spec as world_spec

    def spec(k):
        return world_spec.load(scenario, {"uavs": k, "seed": seed})

    def longest(sp):
        sc = sp.build()
        return float(np.linalg.norm(sc.goals - sc.starts, axis=1).max())

    own = spec(n)
    if n <= REFERENCE_UAVS:
        return own.duration
    return round(own.duration * max(1.0, longest(own) / longest(spec(REFERENCE_UAVS))), 1)


UNSEEN_SEEDS = (901, 902, 903, 904, 905)
"""seeds the shipped checkpoint's training (``hfgat train --seed 0``) never flew: its
missions use 10 000 and up (the T-GAT layers) and 0-21 (DAgger)"""


def parse_args(cells_text: str, stacks_text: str, check_cell) -> tuple[tuple, tuple]:
    """``--cells`` (scenario:uavs pairs, each passed to ``check_cell(scenario, uavs)``) and
    ``--stacks`` (``parse_stack`` names), or a ConfigError saying what is accepted."""
    from agents.attacks import ATTACKS
    from fedmath.aggregate import AGGREGATIONS

    cells = []
    for part in (x.strip() for x in cells_text.split(",") if x.strip()):
        scen, _, n = part.partition(":")
        if not n.isdecimal():
            raise ConfigError(f"--cells: expected scenario:uavs pairs such as swap:30 (got {part[:40]!r})")
        check_cell(scen, int(n))
        cells.append((scen, int(n)))
    stacks = tuple(x for x in stacks_text.split(",") if x)
    if not cells or not stacks or any(parse_stack(x) is None for x in stacks):
        raise ConfigError(f"--cells/--stacks: expected at least one cell, and stacks from hfgat, hfgat+shield, "
                          f"geometric, orca, hfgat+fl, hfgat+fl+dp=static:EPS|off, hfgat+fl+ATTACK/AGG, a federated "
                          f"one ending in +trust=R (R from 0 to 100) "
                          f"(ATTACK one of {', '.join(ATTACKS)}, "
                          f"AGG one of {', '.join(AGGREGATIONS)}) (got {cells_text!r}, {stacks_text!r})")
    return tuple(cells), stacks


def warnings_of(res: dict, folder: Path) -> list[dict] | None:
    """``hfgat.metrics.collision_warnings`` of a run's UAV-UAV collisions, from its
    trajectory and its world's radio and sensors (None without a trajectory, or results
    that do not say their collisions and world)."""
    from ..metrics import collision_warnings

    events = (res.get("collision") or {}).get("events")
    if events is None or "spec" not in res:
        return None
    if not any(e.get("with") == "uav" for e in events):
        return []
    path = folder / "trajectory.npz"
    if not path.is_file():
        return None
    sp = res["spec"]
    with np.load(path) as z:
        traj = z["positions"]
    return collision_warnings(traj, events, 1.0 / sp["world"]["decision_hz"], sp["radio"]["max_neighbours"],
                              sp["radio"]["range_m"], sp["sensors"]["max_detections"], sp["sensors"]["range_m"])


def dodge_time(res: dict) -> float | None:
    """``hfgat.metrics.dodge_time_s`` for a run's world: bodies touch at twice the UAV
    radius; the airframe the shield and the policy predict with (a test checks it is the world's)."""
    from agents.shield import AIRFRAME

    from ..metrics import dodge_time_s

    if "spec" not in res:
        return None
    w = res["spec"]["world"]
    return round(dodge_time_s(2.0 * w["uav_radius"], AIRFRAME.a_horizontal, 1.0 / w["decision_hz"]), 3)


def _row(scenario: str, n: int, stack: str, seed: int, res: dict, folder: Path) -> dict:
    """One run's line of policy.json, from its results (and, for its collisions' warning
    times, its trajectory under ``folder``); ``uav_times``: each UAV's time to goal if it
    succeeded (None if not), by id, for the paired comparison."""
    byz = set((res.get("federated") or {}).get("byzantine_uavs", []))
    honest = [u for u in res["uavs"] if u["id"] not in byz]
    return {"scenario": scenario, "uavs": n, "stack": stack, "seed": seed,
            "collision_rate": res["collision_rate"], "success_rate": res["success_rate"],
            "honest_collision_rate": round(sum(bool(u["collided"]) for u in honest) / len(honest), 4),
            "honest_success_rate": round(sum(bool(u["success"]) for u in honest) / len(honest), 4),
            "mean_time_to_goal_s": mission_score(res["uavs"])["mean_time_to_goal_s"],
            "shield_interventions": (res.get("shield_interventions") or {}).get("decisions", 0),
            "decision_p95_ms": res["decision_latency_ms"]["layers_1_and_2"]["p95"],
            "duration_s": res["duration_s"], "sim_s": res["sim_time_s"], "wall_s": res["wall_s"],
            "collision_warnings": warnings_of(res, folder), "dodge_time_s": dodge_time(res),
            "uav_times": [u["time_to_goal_s"] if u["success"] else None for u in sorted(res["uavs"], key=lambda u: u["id"])]}


def paired_time(rows: list[dict], scenario: str, n: int, stack: str, other: str) -> dict | None:
    """``stack``'s time to goal against ``other``'s on the UAVs that succeeded under both
    (same seed, same UAV: the same trip), so that a stack that loses its long trips does
    not look fast: per seed, the relative difference of the two means over those UAVs,
    its mean and se over the seeds; over all those trips, each stack's mean time and
    whether ``stack``'s is no worse (unrounded); how many trips it compares. None without
    a common arrival."""
    def by_seed(st):
        return {r["seed"]: r.get("uav_times") for r in rows if (r["scenario"], r["uavs"], r["stack"]) == (scenario, n, st)}

    mine, theirs = by_seed(stack), by_seed(other)
    rel, pooled = [], []
    for seed in sorted(set(mine) & set(theirs)):
        a, b = mine[seed], theirs[seed]
        if a is None or b is None or len(a) != len(b):
            continue
        both = [(x, y) for x, y in zip(a, b) if x is not None and y is not None]
        if both:
            x, y = np.mean(both, axis=0)
            rel.append(float(x / y - 1.0))
            pooled += both
    if not rel:
        return None
    x, y = np.sum(pooled, axis=0)
    return {"relative_difference": mean_se(rel), "trips": len(pooled),
            "mean_s": [round(float(x) / len(pooled), 3), round(float(y) / len(pooled), 3)], "no_worse": bool(x <= y)}


def policy(out_dir: str, cells=(("swap", 30), ("crossing", 30)), stacks=STACKS, seeds=UNSEEN_SEEDS,
           duration: float | None = None, summarize_only: bool = False) -> dict:
    """Fly every (cell, stack, seed) and write policy.json and policy.png; with
    ``summarize_only``, read the runs already under ``out_dir``/policy-runs instead (a
    ConfigError, before anything is read, if one is missing)."""
    out = Path(out_dir)
    runs_dir = out / "policy-runs"
    names = [(scenario, n, stack, seed, f"{scenario}-{n}-{stack}-s{seed}".replace("/", "@"))
             for scenario, n in cells for stack in stacks for seed in seeds]
    if summarize_only:
        missing = [name for *_, name in names if not (runs_dir / name / "results.json").is_file()]
        if missing:
            raise ConfigError(f"--summarize-only: expected the runs of every cell, stack and seed under {runs_dir} "
                              f"(missing {len(missing)}, e.g. {missing[0]})")
    rows = []
    for scenario, n, stack, seed, name in names:
        if summarize_only:
            res = json.loads((runs_dir / name / "results.json").read_text())
        else:
            print(f"bench policy [{len(rows) + 1}/{len(names)}] {name} ...", file=sys.stderr, flush=True)
            kw = parse_stack(stack)
            if kw.get("attack"):
                kw["byzantine"] = max(1, round(BYZANTINE_SHARE * n))
            opts = RunOptions(scenario, n, duration or cell_duration(scenario, n, seed), seed, "lockstep",
                              True, str(runs_dir / name), quiet=True, figures=False, **kw)
            res = fly(opts)
            write_run_provenance(runs_dir / name, opts.checkpoint_path)
        rows.append(_row(scenario, n, stack, seed, res, runs_dir / name))
    summary = {}
    for scenario, n in cells:
        for stack in stacks:
            rs = [r for r in rows if (r["scenario"], r["uavs"], r["stack"]) == (scenario, n, stack)]
            summary[f"{scenario}-{n}-{stack}"] = {
                k: mean_se(r[k] for r in rs) for k in ("collision_rate", "success_rate", "mean_time_to_goal_s",
                                                       "honest_collision_rate", "honest_success_rate")
            } | {"shield_interventions": int(sum(r["shield_interventions"] for r in rs)),
                 "collision_warning_s": warning_summary(rs)}
            if stack != "hfgat" and "hfgat" in stacks:
                summary[f"{scenario}-{n}-{stack}"]["hfgat_time_on_common_arrivals"] = paired_time(
                    rows, scenario, n, "hfgat", stack)
    doc = {"benchmark": "policy", "clock": "lockstep", "byzantine_share": BYZANTINE_SHARE, "seeds": list(seeds),
           "cells": [{"scenario": s, "uavs": n} for s, n in cells], "stacks": list(stacks), "runs": rows,
           "summary": summary, "targets": _targets(summary, cells, stacks)}
    doc["runs_provenance"] = runs_provenance(out, runs_dir, [name for *_, name in names], doc)
    doc = write_results(doc, out, "policy", _figure)
    print(json.dumps(summary, indent=1))
    if any(parse_stack(s)["fl"] for s in stacks) and not summarize_only:
        from .probe import probe_runs

        probe_runs(out)
    return doc


def write_run_provenance(folder: Path, checkpoint: Path) -> None:
    """``provenance.json`` beside a run's results: the code (``harness.provenance``) and the
    checkpoint's sha256 that flew it, so that a policy.json rebuilt from runs of several
    sessions says what flew each one."""
    digest = hashlib.sha256(checkpoint.read_bytes()).hexdigest()
    (folder / "provenance.json").write_text(json.dumps(provenance() | {"checkpoint_sha256": digest}, indent=1))


def runs_provenance(out: Path, runs_dir: Path, names: list[str], doc: dict) -> list[dict]:
    """What flew the runs: one entry per (git commit, uncommitted changes, checkpoint) with
    the runs it flew (their ``provenance.json``). Runs without one are attributed to the
    earlier policy.json's runs when it was of the same cells, stacks and seeds, else said
    unknown."""
    groups: dict[tuple, dict] = {}
    legacy: list[str] = []
    for name in names:
        try:
            p = json.loads((runs_dir / name / "provenance.json").read_text())
            key = (p["git_commit"], p["uncommitted_changes"], p["checkpoint_sha256"])
        except (OSError, ValueError, KeyError, TypeError):
            legacy.append(name)
            continue
        g = groups.setdefault(key, {"git_commit": key[0], "uncommitted_changes": key[1],
                                    "checkpoint_sha256": key[2], "first_written_utc": p.get("written_utc"),
                                    "runs": []})
        g["runs"].append(name)
    return list(groups.values()) + (_inherited_provenance(out, doc, legacy) if legacy else [])


def _inherited_provenance(out: Path, doc: dict, names: list[str]) -> list[dict]:
    """``runs_provenance`` entries for runs without their own: what the earlier policy.json
    under ``out`` (of the same cells, stacks and seeds) said of them, each run in the entry
    it had there (or, from before runs recorded it, the earlier file's one provenance)."""
    def unknown(why, runs):
        return {"flown_by": why, "checkpoint_sha256": "unknown (flown before runs recorded it)", "runs": runs}

    try:
        before = json.loads((out / "policy.json").read_text())
        same = all(before.get(k) == doc[k] for k in ("cells", "stacks", "seeds"))
        was = before.get("runs_provenance") or before["provenance"]
    except (OSError, ValueError, KeyError, AttributeError, TypeError):
        return [unknown("unknown (no earlier policy.json)", names)]
    if not same:
        return [unknown("unknown (the earlier policy.json was of other cells, stacks or seeds)", names)]
    if not isinstance(was, list):
        return [unknown(was, names)]
    entries = [e | {"runs": [n for n in e.get("runs", []) if n in names]} for e in was if isinstance(e, dict)]
    entries = [e for e in entries if e["runs"]]
    held = {n for e in entries for n in e["runs"]}
    left = [n for n in names if n not in held]
    return entries + ([unknown("unknown (not in the earlier policy.json's runs_provenance)", left)] if left else [])


def warning_summary(rows: list[dict]) -> dict | None:
    """The warning times of a cell's collisions (``warnings_of``) pooled over its runs:
    p50 and the largest, and how many were shorter than the dodge time (no policy on the
    UAV could have avoided those); None when a run's trajectory is missing."""
    got = [r.get("collision_warnings") for r in rows]
    if any(g is None for g in got):
        return None
    w = [e["warning_s"] for g in got for e in g]
    dodge = min(r["dodge_time_s"] for r in rows)         # every run's results said their world
    return {"events": len(w), "p50": float(np.median(w)) if w else None, "max": max(w) if w else None,
            "below_dodge_time": sum(x < dodge for x in w), "dodge_time_s": dodge}


def _targets(summary: dict, cells, stacks) -> dict:
    """Issue 21's clean targets, for the cells run: HF-GAT with the shield off at most 1 %
    collisions and at least 97 % success, its time to goal no worse than the geometric
    controller's and ORCA's (over each stack's own arrivals, and on the trips both
    completed), and on swap at least 5 % below the geometric controller's; with the
    shield on, at most 0.2 % collisions."""
    t = {}
    for scenario, n in cells:
        cell = f"{scenario}-{n}"

        def m(stack, key):
            return summary.get(f"{cell}-{stack}", {}).get(key, {}).get("mean")

        hf = m("hfgat", "collision_rate")
        if hf is not None:
            t[f"{cell}_collisions_at_most_0.01"] = hf <= 0.01
            t[f"{cell}_success_at_least_0.97"] = m("hfgat", "success_rate") >= 0.97
        tg = m("hfgat", "mean_time_to_goal_s")
        for other in ("geometric", "orca"):
            if tg is not None and m(other, "mean_time_to_goal_s") is not None:
                t[f"{cell}_time_to_goal_no_worse_than_{other}"] = tg <= m(other, "mean_time_to_goal_s")
            paired = summary.get(f"{cell}-{other}", {}).get("hfgat_time_on_common_arrivals")
            if paired:
                # the same, on the trips both stacks completed (the mean above is over each one's own arrivals)
                t[f"{cell}_time_on_common_arrivals_no_worse_than_{other}"] = paired["no_worse"]
        if scenario == "swap" and tg is not None and m("geometric", "mean_time_to_goal_s") is not None:
            t[f"{cell}_time_to_goal_5pct_below_geometric"] = tg <= 0.95 * m("geometric", "mean_time_to_goal_s")
        if "hfgat+shield" in stacks and m("hfgat+shield", "collision_rate") is not None:
            t[f"{cell}_shield_on_collisions_at_most_0.002"] = m("hfgat+shield", "collision_rate") <= 0.002
        for stack in stacks:
            kw = parse_stack(stack)
            if not kw.get("attack") or m(stack, "collision_rate") is None:
                continue
            a = kw["attack"]
            trust = "" if "trust_radius" not in kw else f"_trust_{kw['trust_radius']:g}"
            if kw["aggregation"] == "trimmed-mean":
                t[f"{cell}_{a}_trimmed_mean{trust}_collisions_at_most_0.03"] = m(stack, "collision_rate") <= 0.03
                t[f"{cell}_{a}_trimmed_mean{trust}_success_at_least_0.93"] = m(stack, "success_rate") >= 0.93
            elif m(f"hfgat+fl+{a}/trimmed-mean", "collision_rate") is not None:
                # FedAvg's damage: at least 5 times the trimmed mean's (Algorithm 1 as a run
                # gets it) collisions (a run with none under the trimmed mean counts as one
                # collision's rate, 1 / n)
                floor = max(m(f"hfgat+fl+{a}/trimmed-mean", "collision_rate"), 1.0 / n)
                t[f"{cell}_{a}_fedavg{trust}_collisions_at_least_5x_trimmed_mean"] = (
                    m(stack, "collision_rate") >= 5 * floor)
    from .probe import privacy_targets

    t.update(privacy_targets(summary, lambda s: s.get("success_rate", {}).get("mean"), "success"))
    return t


def _figure(doc: dict, path: Path) -> None:
    from ..figures import pyplot

    plt = pyplot()
    cells = [f"{c['scenario']}-{c['uavs']}" for c in doc["cells"]]
    stacks = doc["stacks"]
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.8))
    width = 0.8 / len(stacks)
    for a, key, title in zip(ax, ("collision_rate", "success_rate", "mean_time_to_goal_s"),
                             ("collision rate", "success rate", "mean time to goal (s)")):
        for k, stack in enumerate(stacks):
            vals = [doc["summary"][f"{c}-{stack}"][key] for c in cells]
            a.bar(np.arange(len(cells)) + k * width, [v["mean"] or 0 for v in vals], width,
                  yerr=[v["se"] or 0 for v in vals], label=stack, capsize=2)
        a.set(xticks=np.arange(len(cells)) + width * (len(stacks) - 1) / 2, xticklabels=cells, title=title)
    ax[0].legend(fontsize=8)
    fig.suptitle(f"lockstep, multi-process, seeds {doc['seeds']} (mean +- se); HF-GAT shield off unless +shield",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
