"""What a run's results say, collected from the files its processes wrote: the ledger
peers' and the regional servers' results pooled, the malformed and callback-error counts
of every process kind, order agreement among the live honest peers, and the summary
lines ``hfgat run`` prints."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .stats import percentiles


@dataclass
class Processes:
    """What a run's supervisor knows of its processes: the launcher from watching its
    children, or ``hfgat world`` from its deployment's reports."""

    uav_pids: dict[int, int] = field(default_factory=dict)
    uav_hosts: dict[int, str] = field(default_factory=dict)
    """UAV id -> the host it ran on (a deployment's run; empty: one host)"""
    uav_pss: dict[int, float] = field(default_factory=dict)
    """UAV id -> proportional set size, MB"""
    other_pss: dict[str, float] = field(default_factory=dict)
    """role -> the PSS of its processes together, MB"""
    cpu: dict[str, float] = field(default_factory=dict)
    """role -> CPU seconds of its processes"""
    cpu_basis: str = ""
    deaths: list[dict] = field(default_factory=list)
    killed_at_stop: list = field(default_factory=list)
    stop_s: dict[str, float] = field(default_factory=dict)
    """role -> the longest any of its processes took from SIGTERM to exit, s"""
    malformed: int = 0
    """messages the supervisor itself dropped"""
    errors: int = 0
    """exceptions its receive paths caught"""
    failure: str | None = None
    hosts: dict[str, list[str]] | None = None
    """host -> the processes that reported from it (a deployment's run; None: one host)"""


def compose(out: Path, world: dict, run: dict, procs: Processes, fl: dict | None, ledger: dict | None,
            wall: float) -> dict:
    """``results.json`` from the world's results, the run's description (``run``: run,
    scenario, n_uavs, seed, duration_s, avoidance, stack, privacy_epsilon_per_m, spec),
    what the supervisor knows of the processes, and the federated and ledger sections."""
    died = {d["uav"]: d for d in procs.deaths if d["role"] == "uav"}
    for u in world["uavs"]:
        u["pid"] = procs.uav_pids.get(u["id"])
        if procs.uav_hosts:
            u["host"] = procs.uav_hosts.get(u["id"])
        u["pss_mb"] = round(procs.uav_pss[u["id"]], 2) if procs.uav_pss.get(u["id"]) is not None else None
        u["process_died"] = died.get(u["id"])
    pss = np.array([v for v in procs.uav_pss.values() if v is not None])
    malformed, raised = drop_counts(out, world, procs.malformed, procs.errors)
    spec = run.pop("spec")
    return {
        **run,
        **{k: v for k, v in world.items() if k not in ("uavs", "world_cpu_s")},
        "launcher_wall_s": round(wall, 2),
        **({"end_reason": "failed", "world_end_reason": world.get("end_reason")} if procs.failure else {}),
        "failure": procs.failure,
        "process_deaths": procs.deaths,
        "processes_killed_at_stop": procs.killed_at_stop,
        "stop_seconds": procs.stop_s,
        "malformed_messages": malformed,
        "callback_errors": raised,
        "memory": {"uav_pss_mb": {"mean": round(float(pss.mean()), 2) if pss.size else None,
                                  "max": round(float(pss.max()), 2) if pss.size else None},
                   "uav_pss_total_mb": round(float(pss.sum()), 1),
                   "other_pss_mb": {k: round(v, 1) for k, v in procs.other_pss.items()},
                   "total_pss_mb": round(float(pss.sum()) + sum(procs.other_pss.values()), 1)},
        "cpu_seconds": {**procs.cpu, "world": world.get("world_cpu_s"),
                        "basis": f"{procs.cpu_basis} (this machine: {os.cpu_count()} CPUs)"},
        "uav_cpu_ms_per_decision": (round(1000.0 * procs.cpu.get("uav", 0.0) / world["observations_answered"], 3)
                                    if world.get("observations_answered") else None),
        "distinct_uav_pids": len({(u.get("host"), u["pid"]) for u in world["uavs"] if u["pid"]}),
        **({"hosts": procs.hosts} if procs.hosts is not None else {}),
        "federated": fl,
        "ledger": ledger,
        "spec": spec,
        "uavs": world["uavs"],
    }


def ledger_results(out: Path, n_peers: int, forkers: set[int], deaths: list[dict]) -> dict | None:
    """The ledger peers' results (ledger/ledger-<i>.json) pooled; order agreement is judged
    among the live honest peers. None if no peer wrote any."""
    peers = _read_all(out, "ledger/ledger-*.json")
    if not peers:
        return None
    dead = sorted({d["id"] for d in deaths if d["role"] == "ledger"})
    honest = [p for p in peers if p["peer"] not in forkers]
    live_honest = [p for p in honest if p["peer"] not in dead]
    agreement = order_agreement({p["peer"]: p["order"] for p in live_honest})
    audit = [p.get("audit", {}) for p in peers]
    dht = [p.get("dht", {}) for p in peers]

    def total(rows, key):
        return sum(int(r.get(key, 0)) for r in rows)

    return {"peers": n_peers, "peers_reporting": [p["peer"] for p in peers], "dead_peers": dead,
            "events": [p["events"] for p in peers],
            "ordered_events": [p["ordered_events"] for p in peers],
            "ordered_decisions": [p["ordered_transactions"] for p in peers],
            "ordered_by_kind": peers[0].get("ordered_by_kind", {}),
            "submissions_unauthorized": total(audit, "submissions_unauthorized"),
            "callback_errors": total(peers, "callback_errors"),
            **agreement,
            "forking_peers": sorted(forkers),
            "forkers_detected_by": {str(f): [p["peer"] for p in honest if f in p.get("forkers", [])]
                                    for f in sorted(forkers)},
            "consensus_latency_ms": percentiles([x for p in peers for x in p["consensus_latency_ms"]]),
            "critical_events": {
                "proofs_received": total(audit, "proofs_received"),
                "proofs_rejected": total(audit, "proofs_rejected"),
                "logged": [a.get("logged", 0) for a in audit],
                "cosigned_tree_size": [a.get("cosigned_tree_size", 0) for a in audit],
                "cosigners": [a.get("cosigners", 0) for a in audit],
                "audit_records_stored": total(audit, "audit_records_stored"),
                "audit_store_failed": total(audit, "audit_store_failed"),
                "mean_replicas": rate(total(audit, "audit_store_replicas"), total(audit, "audit_records_stored")),
                "record_delay_ms": percentiles([x for a in audit for x in a.get("record_delays_ms", [])]),
                "sth_interval_s": audit[0].get("sth_interval_s") if audit else None,
                "audit_records_dir": str(out / "ledger" / "audit"),
            },
            "dht": {"records_held": [d.get("records_held", 0) for d in dht],
                    "rpc_timeouts": total(dht, "rpc_timeouts"), "read_repairs": total(dht, "read_repairs"),
                    "forged": total(dht, "forged"), "malformed": total(dht, "malformed")}}


def fl_results(out: Path, opts, byzantine: list[int], server_deaths: list[dict]) -> dict:
    """Per region (from the server that led at the end), the detection rates of
    Byzantine versus honest updates, threat over time, epsilon spent per UAV."""
    regions = {}
    byz = set(byzantine)
    tot = {"byz_rej": 0, "byz_all": 0, "hon_rej": 0, "hon_all": 0, "byz_rej_persistent": 0, "hon_rej_persistent": 0,
           "byz_rej_repeat": 0, "hon_rej_repeat": 0}
    eps: dict[str, float] = {}
    for d in _read_all(out, "regions/region*.json"):
        regions.setdefault(d["region"], []).append(d)
    out = {"aggregation": opts.aggregation, "server_lr": opts.server_lr, "trust_radius": opts.server_trust_radius,
           "dp": opts.dp,
           "fl_pos_weight": opts.fl_pos_weight, "fl_experience": opts.fl_experience,
           "byzantine_uavs": byzantine,
           "attack": opts.attack or None, "server_deaths": server_deaths, "regions": []}
    for r, servers in sorted(regions.items()):
        lead = max(servers, key=lambda d: (d["published"], -d["index"]))
        acc = {int(k): v for k, v in lead["accepted"].items()}
        rej = {int(k): v for k, v in lead["rejected"].items()}
        pers = {int(k): v for k, v in lead.get("rejected_persistent", {}).items()}
        reps = {int(k): v for k, v in lead.get("rejected_repeat", {}).items()}
        why = {int(k): v for k, v in lead.get("rejected_why", {}).items()}
        per_uav = []
        for u in lead["members"]:
            a, j, jp, jr = acc.get(u, 0), rej.get(u, 0), pers.get(u, 0), reps.get(u, 0)
            kind = "byz" if u in byz else "hon"
            tot[f"{kind}_rej"] += j
            tot[f"{kind}_all"] += a + j
            tot[f"{kind}_rej_persistent"] += jp
            tot[f"{kind}_rej_repeat"] += jr
            per_uav.append({"uav": u, "byzantine": u in byz, "accepted": a, "rejected": j,
                            "rejected_persistent_bias": jp, "rejected_repeat": jr, "rejected_why": why.get(u, {})})
        eps.update(lead["epsilon_spent"])
        out["regions"].append({"region": r, "led_by": lead["server"], "model_version": lead["version"],
                               "f": lead["f"], "quorum": lead["quorum"], "per_uav": per_uav,
                               "policy_refused": lead.get("policy_refused", 0),
                               "threat": lead["threat"], "models": lead["models"], "theta": lead.get("theta"),
                               "trust_radius": lead.get("trust_radius"), "from_theta0": lead.get("from_theta0"),
                               "trust_bounded": lead.get("trust_bounded", 0),
                               "quarantine_proposed": lead.get("quarantine_proposed", []),
                               "quarantine_effective": sorted({u for s in servers
                                                               for u in s.get("quarantine_effective", [])}),
                               "models_adopted": sorted({m for s in servers for m in s.get("models_adopted", [])}),
                               "servers": [{"server": s["server"], "published": s["published"],
                                            "leader_since_s": s["leader_since_s"]} for s in servers]})
    out["detection"] = {"byzantine_rejection_rate": rate(tot["byz_rej"], tot["byz_all"]),
                        "honest_rejection_rate": rate(tot["hon_rej"], tot["hon_all"]), **tot}
    vals = [v for v in eps.values()]
    out["epsilon_spent"] = {"per_uav": eps, "mean": round(float(np.mean(vals)), 4) if vals else None,
                            "max": round(float(np.max(vals)), 4) if vals else None}
    return out


def partial_world(reason: str, progress, clock: str, n_uavs: int) -> dict:
    """What the launcher knows of the mission when the world wrote nothing (it or a
    router died): the last progress report and the UAVs."""
    p = progress
    return {"end_reason": reason, "complete": False, "clock": clock,
            "last_progress": None if p is None else {"tick": p.tick, "t": p.t, "alive": p.alive,
                                                     "reached": p.reached, "collided": p.collided},
            "sim_time_s": p.t if p else 0.0, "ticks": p.tick if p else 0,
            "uavs": [{"id": i} for i in range(n_uavs)]}

def drop_counts(out: Path, world: dict, launcher_malformed: int, launcher_errors: int) -> tuple[dict, dict]:
    """Messages dropped, by the kind of process that dropped them (the world and, from
    their last actions, the UAVs; the regional servers; the ledger peers with their DHT
    nodes; the launcher): (as malformed, because a receive path raised on them, which is
    0 everywhere in a healthy run). Each server's and peer's results are read once."""
    servers, peers = _read_all(out, "regions/region*.json"), _read_all(out, "ledger/ledger-*.json")

    def errors(rows):
        return sum(sum(v.values()) if isinstance(v := d.get("callback_errors", 0), dict) else int(v) for d in rows)

    malformed = {"world": world.get("malformed_messages", {}).get("world"),
                 "agents": world.get("malformed_messages", {}).get("agents"),
                 "regional_servers": sum(int(d.get("malformed", 0)) for d in servers),
                 "ledger_peers": sum(int(d.get("malformed", 0)) for d in peers), "launcher": launcher_malformed}
    malformed["total"] = sum(v for v in malformed.values() if v)
    malformed["basis"] = ("agents: each UAV's count as of its last action; ledger_peers: the peers that wrote "
                          "results (a killed one could not)")
    raised = {"world": sum(world.get("callback_errors", {}).values()), "regional_servers": errors(servers),
              "ledger_peers": errors(peers), "launcher": launcher_errors}
    return malformed, raised


def _read_all(out: Path, pattern: str) -> list[dict]:
    """The JSON files under ``out`` that match ``pattern`` (those that cannot be read are
    left out: a process killed while writing)."""
    found = []
    for f in sorted(out.glob(pattern)):
        try:
            found.append(json.loads(f.read_text()))
        except (OSError, ValueError):
            pass
    return found


ORDER_LAG_EVENTS = 50
"""an honest peer's order may trail the longest by this many events (or a tenth of it)
when the peers are stopped: the events of the last rounds, still being decided"""


def order_agreement(orders: dict[int, list[str]]) -> dict:
    """Do the live honest peers agree on one order? Each order must be a prefix of the
    longest (safety), and none may trail it by more than ORDER_LAG_EVENTS or a tenth of
    its length (a peer that ordered nothing, or stopped ordering, is lagging: liveness).
    None when nothing was ordered (no live honest peer, or no event): no order to agree on."""
    longest = max(orders.values(), key=len, default=[])
    consistent = all(o == longest[:len(o)] for o in orders.values())
    allowed = max(ORDER_LAG_EVENTS, len(longest) // 10)
    lagging = sorted(p for p, o in orders.items() if len(longest) - len(o) > allowed)
    return {"orders_agree": (consistent and not lagging) if longest else None, "orders_consistent": consistent,
            "orders_judged_among": sorted(orders), "lagging_peers": lagging,
            "ordered_lengths": {str(p): len(o) for p, o in sorted(orders.items())}}


def rate(num: int, den: int):
    return round(num / den, 4) if den else None


def summary_lines(res: dict) -> list[str]:
    lat = res["decision_latency_ms"]
    mem = res["memory"]["uav_pss_mb"]
    extra = []
    if lat.get("layer1", {}).get("n"):
        ra = res.get("risk_accuracy") or {}
        auc = ra.get("auc")
        rr = res.get("regional_risk_accuracy") or {}
        rauc = rr.get("auc")
        ba = ra.get("balanced_accuracy")
        extra.append(f"layer 1 p95 {lat['layer1']['p95']} ms, layers 1+2 p95 {lat['layers_1_and_2']['p95']} ms; "
                     f"reflexive share {res['reflexive_share']:.4f}; risk AUC layer 1 "
                     f"{'n/a' if auc is None else f'{auc:.4f}'} (balanced accuracy at 0.8 "
                     f"{'n/a' if ba is None else f'{ba:.4f}'}, {ra.get('predictions', 0)} predictions), layer 2 "
                     f"{'n/a' if rauc is None else f'{rauc:.4f}'} ({rr.get('predictions', 0)})")
    fl = res.get("federated")
    if fl:
        det = fl["detection"]
        extra.append(f"federated ({fl['aggregation']}, dp {fl['dp']}): {len(fl['byzantine_uavs'])} Byzantine "
                     f"({fl['attack']}); rejected Byzantine {det['byzantine_rejection_rate']}, honest "
                     f"{det['honest_rejection_rate']}; epsilon spent mean {fl['epsilon_spent']['mean']} "
                     f"max {fl['epsilon_spent']['max']}")
    return extra + [
        f"end: {res['end_reason']} at t = {res['sim_time_s']:.1f} s ({res['ticks']} ticks, {res['wall_s']:.1f} s wall, "
        f"{res['wall_s_per_sim_s']:.2f} wall s per sim s)",
        f"collision rate {res['collision_rate']:.3f}   success rate {res['success_rate']:.3f}   "
        f"(collision < {res['collision']['collision_distance_m'] - res['collision']['tolerance_m']:.2f} m)   "
        f"shield {'on' if res.get('shield') else 'off'}"
        + (f", {res.get('shield_interventions', {}).get('decisions', 0)} interventions" if res.get("shield") else ""),
        f"agent compute p50/p95/p99 {lat['agent_compute']['p50']}/{lat['agent_compute']['p95']}/{lat['agent_compute']['p99']} ms   "
        f"end-to-end p50/p95/p99 {lat['end_to_end']['p50']}/{lat['end_to_end']['p95']}/{lat['end_to_end']['p99']} ms",
        f"{res['messages_per_uav_per_s']} msg and {res['bytes_per_uav_per_s']:.0f} B per UAV per s; "
        f"malformed {res['malformed_messages']['total']}; UAV PSS mean {mem['mean']} MB max {mem['max']} MB; "
        f"{res['distinct_uav_pids']} UAV pids; deaths {len(res['process_deaths'])}",
    ]
