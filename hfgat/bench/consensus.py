"""Consensus latency on loopback: one network condition of ``bench ledger`` (submission
to final order at every honest peer), the transport-free consensus model, the latency
targets, and ``bench consensus`` (the clean condition repeated beside a yardstick of the
machine's speed, optionally pinned to fewer CPUs)."""

from __future__ import annotations

import hashlib
import random
import sys
import tempfile
import threading
import time
from contextlib import nullcontext
from pathlib import Path

import msgpack
import numpy as np
import zenoh
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
from cryptography.hazmat.primitives.serialization import Encoding, PublicFormat

from hfgat.ledger_wire import make_event
from ledger.hashgraph import Hashgraph
from hfgat.identity import public_bytes

from .. import netfault
from ..decisions import SUBMIT_COPIES, submit
from ..ed25519 import verify
from ..figures import pyplot
from ..keys import Keys
from ..stats import percentiles
from ..zconf import client_config
from .harness import OnCores, host_cpu, host_shares, speed_yardstick, usable_cpus, write_results
from .peernet import PeerNet, wait_alive


def consensus_condition(tmp: Path, peers: int, transactions: int, interval_ms: float, tag: str,
                        crash: int | None = None, fork: int | None = None, loss_percent: float = 0.0,
                        peer_cfg: dict | None = None, copies: int = SUBMIT_COPIES) -> dict:
    """Submission (through ``copies`` random honest live peers, as a regional server
    submits) to final order at every honest live peer, for one network condition."""
    if loss_percent and netfault.available():
        return {"condition": tag, "skipped": netfault.available()}
    run = f"bl{tag.replace('_', '')[:10]}"
    extra = {i: dict(peer_cfg or {}) for i in range(peers)}
    if fork is not None:
        extra[fork]["behaviour"] = "fork"
    net = PeerNet(peers, run, tmp, udp=bool(loss_percent), extra=extra)
    honest = [i for i in range(peers) if i not in (crash, fork)]
    lock = threading.Lock()
    seen: dict[bytes, dict[int, float]] = {}
    sent: dict[bytes, float] = {}
    try:
        keys = Keys(run)
        with zenoh.open(client_config([net.client_ep])) as s:
            def on_order(sample):
                m = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
                with lock:
                    seen.setdefault(m["tx"], {})[m["peer"]] = time.monotonic()

            sub = s.declare_subscriber(keys.ledger_ordered("*"), on_order)
            wait_alive(s, keys, peers)
            time.sleep(1.0)
            if crash is not None:
                net.peer_procs[crash].kill()   # crashed: gone without a word
                time.sleep(0.5)
            rng = random.Random(0)

            def through() -> list[int]:      # distinct honest live peers, at random
                return rng.sample(honest, min(copies, len(honest)))

            resent = 0
            lossy = netfault.ingress_loss(loss_percent, proto="udp", port=net.port) if loss_percent else nullcontext()
            print(f"bench ledger: consensus, {tag}: {peers} peers, {transactions} decisions ...", file=sys.stderr,
                  flush=True)
            host0 = host_cpu()
            with lossy:
                for k in range(transactions):
                    tx = f"adopt model region=0 version={k} sha256={k:064x}".encode()
                    with lock:
                        sent[tx] = time.monotonic()
                    submit(s, keys, tx, through())
                    time.sleep(interval_ms / 1000.0)
                end = time.monotonic() + 60
                retry_at = time.monotonic() + 1.0
                while time.monotonic() < end:
                    if time.monotonic() > retry_at:
                        # a submission lost on the way is sent again (the ledger orders a
                        # decision once however often it comes); latency counts from the first
                        with lock:
                            lost = [tx for tx in sent if not seen.get(tx)]
                        for tx in lost:
                            submit(s, keys, tx, through())
                        resent += len(lost)
                        retry_at = time.monotonic() + 1.0
                    with lock:
                        if all(all(p in seen.get(tx, {}) for p in honest) for tx in sent):
                            break
                        # over a lossy link some copies of the ordered stream are lost: once
                        # every decision was seen ordered somewhere, give the rest a moment
                        if loss_percent and all(seen.get(tx) for tx in sent):
                            time.sleep(3.0)
                            break
                    time.sleep(0.05)
            host1 = host_cpu()
            sub.undeclare()
    finally:
        net.close()

    res = {r["peer"]: r for r in net.results()}
    # when each honest peer ordered each decision, from the peers' own records (the ordered
    # stream itself crosses the lossy link in the loss condition); CLOCK_MONOTONIC is
    # shared by the processes of this host
    lat = []
    for tx, t0 in sent.items():
        d = hashlib.sha256(tx).hexdigest()[:24]
        at = [res.get(p, {}).get("ordered_at", {}).get(d) for p in honest]
        if all(a is not None for a in at):
            lat.append((max(at) - t0) * 1000.0)
    seqs = [res[p]["order"] for p in honest if p in res]
    k = min(len(x) for x in seqs)
    return {"condition": tag, "peers": peers, "honest_live": len(honest), "crashed": crash, "forking": fork,
            "loss_percent": loss_percent, "transport": "udp" if loss_percent else "tcp",
            "decisions": transactions, "submitted_through": copies, "resubmitted": resent, "ordered_at_every_honest_peer": len(lat),
            "orders_agree": len(seqs) == len(honest) and all(x[:k] == seqs[0][:k] for x in seqs),
            "common_prefix_events": k,
            "forker_detected_by": [p for p in honest if fork is not None and fork in res.get(p, {}).get("forkers", [])],
            "consensus_latency_ms": percentiles(lat),
            "gossip": sorted({r.get("gossip", "?") for r in res.values()}),
            "events_per_peer": max((r["events"] for r in res.values()), default=0),
            "host_cpu": host_shares(host0, host1),
            "relay_counts": {k: sum(r.get("relay", {}).get(k, 0) for r in res.values())
                             for k in sorted({k for r in res.values() for k in r.get("relay", {})})}}


def _verify_us(reps: int = 2000) -> dict:
    """One Ed25519 verification, microseconds: libsodium (what the ledger uses) and OpenSSL
    through cryptography (what it used before), same key, message and signature."""
    key = Ed25519PrivateKey.generate()
    pub, msg = public_bytes(key), bytes(200)
    sig, openssl = key.sign(msg), key.public_key()
    t = time.perf_counter()
    for _ in range(reps):
        verify(pub, sig, msg)
    sodium = (time.perf_counter() - t) / reps * 1e6
    t = time.perf_counter()
    for _ in range(reps):
        openssl.verify(sig, msg)
    return {"libsodium": round(sodium, 1), "openssl": round((time.perf_counter() - t) / reps * 1e6, 1)}


def consensus_model(n: int = 7, steps_per_peer: int = 120, seeds: int = 3) -> dict:
    """What the consensus latency target asks of a machine, measured without transport:
    n members build a graph in one process (the real Hashgraph, real Ed25519
    signatures), counting the events made network-wide from an event's creation to its
    final order at every member, and the CPU one insertion costs.

    push: push-sync with random peer choice, one sync = one new event (the receiver's,
    other-parent the sender's head), a sync carries all the sender holds. relay: each
    event is known to all at once and names one of the least recently named half of the
    others to make the next event on top of it. Latency on a real network is at least
    events / (events per second): push, n syncs in parallel; relay, one hop at a time."""
    lags = {"push": [], "relay": []}
    inserts, cpu = 0, 0.0
    for seed in range(seeds):
        rng = random.Random(seed)
        keys = [Ed25519PrivateKey.generate() for _ in range(n)]
        pubs = [k.public_key().public_bytes(Encoding.Raw, PublicFormat.Raw) for k in keys]
        steps = steps_per_peer * n
        # push: every member its own graph
        peers = [Hashgraph(pubs) for _ in range(n)]
        known: list[list] = [[] for _ in range(n)]
        created, done = {}, {}
        c0 = time.process_time()
        for i in range(n):
            e = make_event(keys[i], i, 0, b"", b"", 0)
            peers[i].insert(e, own=True)
            known[i].append(e)
            created[e.hash] = 0
        for step in range(1, steps):
            i, j = rng.sample(range(n), 2)
            for e in known[j]:
                if not peers[i].has(e.hash):
                    peers[i].insert(e)
                    known[i].append(e)
                    inserts += 1
            e = make_event(keys[i], i, len(peers[i].by_creator[i]), peers[i].heads[i], peers[j].heads[j], step)
            peers[i].insert(e, own=True)
            known[i].append(e)
            inserts += 1
            created[e.hash] = step
            common = min(len(p.order) for p in peers)
            for h in peers[0].order[len(done):common]:
                done[h] = step
        cpu += time.process_time() - c0
        lags["push"] += [done[h] - created[h] for h in done if created[h] > steps // 5]   # past the warm-up
        # relay: one graph (every event reaches every member at once)
        g = Hashgraph(pubs)
        created, done, named = {}, {}, [0] * n
        top = None
        for i in range(n):
            top = make_event(keys[i], i, 0, b"", b"", 0)
            g.insert(top, own=True)
            created[top.hash] = 0
        for step in range(1, steps):
            others = [j for j in range(n) if j != top.creator]
            rng.shuffle(others)
            others.sort(key=lambda j: named[j])
            i = rng.choice(others[:max(1, (n - 1) // 2)])
            named[i] = step
            top = make_event(keys[i], i, len(g.by_creator[i]), g.heads[i], top.hash, step)
            g.insert(top, own=True)
            created[top.hash] = step
            for h in g.order[len(done):]:
                done[h] = step
        lags["relay"] += [done[h] - created[h] for h in done if created[h] > steps // 5]
    push, relay = percentiles(lags["push"]), percentiles(lags["relay"])
    per_insert_ms = cpu * 1e3 / inserts
    verify_us = _verify_us()
    need = push["p50"] / 0.030 if push["p50"] else None
    return {"members": n, "seeds": seeds, "syncs_to_order_at_every_member": push,
            "relay_hops_to_order": relay,
            "cpu_ms_per_event_insertion": round(per_insert_ms, 4), "ed25519_verify_us": verify_us,
            "for_p50_30_ms": {"syncs_per_s_network": round(need, 0) if need else None,
                              "gossip_period_ms_per_peer": round(n / need * 1e3, 2) if need else None,
                              "event_insertions_per_s": round(need * n, 0) if need else None,
                              "cores_for_insertion_alone": round(need * n * per_insert_ms / 1e3, 2) if need else None,
                              "relay_hop_ms": round(30.0 / relay["p50"], 2) if relay["p50"] else None}}


CONSENSUS_P50_MS, CONSENSUS_P95_MS = 30.0, 50.0
"""the consensus latency targets (7 peers, clean)"""


def consensus_met(p50: float | None, p95: float | None) -> tuple[bool, bool]:
    """Whether a run's clean consensus latency meets the p50 and the p95 target."""
    return (p50 or 1e9) <= CONSENSUS_P50_MS, (p95 or 1e9) <= CONSENSUS_P95_MS


def latency_target_lines(ax) -> None:
    """The two latency targets as lines across a plot of latencies."""
    ax.axhline(CONSENSUS_P50_MS, color="r", lw=0.8, ls="--",
               label=f"targets {CONSENSUS_P50_MS:.0f} / {CONSENSUS_P95_MS:.0f} ms")
    ax.axhline(CONSENSUS_P95_MS, color="r", lw=0.8)


def ledger_consensus_repeats(out_dir: str, peers: int = 7, repeats: int = 10, transactions: int = 200,
                             gap_s: float = 10.0, name: str = "ledger-consensus-repeats",
                             cores: tuple[int, ...] | None = None) -> dict:
    """The clean consensus condition of ``bench ledger`` ``repeats`` times, ``gap_s``
    apart, each beside a speed yardstick of the machine: how often the latency targets
    hold on this machine, and how the latency follows its speed. ``cores``: each repeat
    runs once on each of these numbers of CPUs, interleaved (the router, the peers and
    the submitting client pinned to them), to show how much of the latency is waiting
    for a core."""
    t0 = time.monotonic()
    rows = []
    plan = [(i, c) for i in range(repeats) for c in (cores or (None,))]
    with tempfile.TemporaryDirectory(prefix="hfgat-ledger-", ignore_cleanup_errors=True) as d:
        tmp = Path(d)
        for k, (i, c) in enumerate(plan):
            if k:
                time.sleep(gap_s)
            speed = speed_yardstick()
            on = "" if c is None else f", on {c} CPU{'s' if c > 1 else ''}"
            print(f"bench consensus: run {k + 1}/{len(plan)}{on} ({speed['ed25519_verify_us']} us per verify) ...",
                  file=sys.stderr, flush=True)
            with OnCores(c):
                r = consensus_condition(tmp, peers, transactions, 20.0, "clean")
            lat = r["consensus_latency_ms"]
            rows.append({"run": k + 1, "at_s": round(time.monotonic() - t0, 1), **speed,
                         "cpus": usable_cpus() if c is None else c,
                         "p50_ms": lat["p50"], "p95_ms": lat["p95"], "events_per_peer": r["events_per_peer"],
                         "bridged": r["relay_counts"].get("made_bridging", 0),
                         "resent": r["relay_counts"].get("resent", 0), **r["host_cpu"],
                         "ordered_at_every_honest_peer": r["ordered_at_every_honest_peer"],
                         "orders_agree": r["orders_agree"]})
    met = [r for r in rows if all(consensus_met(r["p50_ms"], r["p95_ms"]))]

    def corr(a: str, b: str) -> float | None:
        x = np.array([r[a] for r in rows if r[b] is not None and a in r], dtype=float)
        y = np.array([r[b] for r in rows if r[b] is not None and a in r], dtype=float)
        return round(float(np.corrcoef(x, y)[0, 1]), 3) if len(x) > 2 and x.std() > 0 and y.std() > 0 else None

    p50 = [r["p50_ms"] for r in rows if r["p50_ms"] is not None]
    doc = {"benchmark": "ledger-consensus-repeats", "peers": peers, "decisions": transactions,
           "interval_ms": 20.0, "gap_s": gap_s, "rows": rows,
           "runs_meeting_both_targets": len(met), "runs": len(rows),
           "p50_ms_median": round(float(np.median(p50)), 2) if p50 else None,
           "p50_ms_range": [round(min(p50), 2), round(max(p50), 2)] if p50 else None,
           "correlation_p50_with_verify_us": corr("ed25519_verify_us", "p50_ms"),
           "correlation_p50_with_python_loop_ms": corr("python_loop_200k_ms", "p50_ms"),
           "correlation_p50_with_events_per_peer": corr("events_per_peer", "p50_ms"),
           "correlation_p50_with_steal_percent": corr("steal_percent", "p50_ms"),
           "correlation_p95_with_steal_percent": corr("steal_percent", "p95_ms"),
           "correlation_p50_with_idle_percent": corr("idle_percent", "p50_ms"),
           "all_ordered_and_agreeing": all(r["ordered_at_every_honest_peer"] == transactions and r["orders_agree"]
                                           for r in rows),
           "wall_s": round(time.monotonic() - t0, 1),
           "targets": {"share_of_runs_with_p50_at_most_30_and_p95_at_most_50_ms":
                       round(len(met) / len(rows), 3) if rows else None}}
    if cores:
        doc["by_cpus"] = {str(c): _latency_summary([r for r in rows if r["cpus"] == c]) for c in cores}
    return write_results(doc, Path(out_dir), name, _consensus_repeats_figure)


def _latency_summary(rows: list[dict]) -> dict:
    p50 = [r["p50_ms"] for r in rows if r["p50_ms"] is not None]
    p95 = [r["p95_ms"] for r in rows if r["p95_ms"] is not None]
    return {"runs": len(rows), "p50_ms_median": round(float(np.median(p50)), 2) if p50 else None,
            "p95_ms_median": round(float(np.median(p95)), 2) if p95 else None,
            "events_per_peer_median": round(float(np.median([r["events_per_peer"] for r in rows])), 1) if rows else None,
            "runs_meeting_both_targets": sum(all(consensus_met(r["p50_ms"], r["p95_ms"])) for r in rows)}


def _consensus_repeats_figure(doc: dict, path: Path) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(1, 3, figsize=(14, 3.8))
    rows = doc["rows"]
    groups = sorted({r.get("cpus") for r in rows}, key=lambda c: c or 0) if "by_cpus" in doc else [None]
    for c in groups:
        mine = [r for r in rows if c is None or r.get("cpus") == c]
        tag = "" if c is None else f", {c} CPU{'s' if c > 1 else ''}"
        ax[0].plot([r["run"] for r in mine], [r["p50_ms"] or 0 for r in mine], "o-", label=f"p50{tag}")
        ax[0].plot([r["run"] for r in mine], [r["p95_ms"] or 0 for r in mine], "s--", label=f"p95{tag}")
        ax[1].scatter([r["events_per_peer"] for r in mine], [r["p50_ms"] or 0 for r in mine], label=tag[2:] or None)
    latency_target_lines(ax[0])
    ax[0].set(xlabel=f"run ({doc['gap_s']:.0f} s apart)", ylabel="ms",
              title=f"clean consensus latency, {doc['peers']} peers")
    ax[0].legend(fontsize=8)
    if len(groups) > 1:
        ax[1].legend(fontsize=8)
    ax[1].set(xlabel="events per peer (the chain's speed)", ylabel="p50 ms",
              title=f"p50 against the chain's speed (r = {doc['correlation_p50_with_events_per_peer']})")
    st = [r for r in rows if "steal_percent" in r]
    ax[2].scatter([r["steal_percent"] for r in st], [r["p95_ms"] or 0 for r in st], color="tab:red")
    ax[2].set(xlabel="CPU time stolen by the host during the run, %", ylabel="p95 ms",
              title=f"p95 against steal (r = {doc.get('correlation_p95_with_steal_percent')})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
