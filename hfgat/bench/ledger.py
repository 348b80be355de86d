"""``hfgat bench ledger``: layer 3 on loopback. Consensus latency under each network
condition, the DHT's get latency and lookup rounds, the audit overhead against
blockchain logging, the consensus model and the range proofs' timing, in one result."""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import zenoh
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from compliance.zk import prove_at_most, verify_at_most
from ledger.dht import DHTNode
from ledger.dht_host import node_ids
from hfgat.keys import Keys
from hfgat.records import sign

from ..figures import pyplot
from ..proc import child_env, stop_processes
from ..stats import percentiles
from ..zconf import client_config, free_port, tcp_endpoint, wait_port
from .audit import audit_repeated
from .consensus import consensus_condition, consensus_met, consensus_model, latency_target_lines
from .harness import write_results


def _dht(tmp: Path, nodes: int, gets: int, per_host: int = 16) -> dict:
    """Get latency and lookup rounds in a DHT of ``nodes`` nodes hosted by several
    processes (each node its own Zenoh session), read from a client node."""
    port = free_port()
    ep = tcp_endpoint("127.0.0.1", port)
    keys = Keys("benchdht")
    procs = [subprocess.Popen([sys.executable, "-m", "hfgat.router", "--listen", ep, "--run", "benchdht"],
                              start_new_session=True, env=child_env())]
    try:
        wait_port("127.0.0.1", port, 20)
        for first in range(0, nodes, per_host):
            procs.append(subprocess.Popen([sys.executable, "-m", "ledger.dht_host", "--connect", ep, "--run", keys.run,
                                           "--first", str(first), "--count", str(min(per_host, nodes - first)),
                                           "--seed", "3"], start_new_session=True, env=child_env()))
        with zenoh.open(client_config([ep])) as s:
            up = set()
            ls = s.liveliness().declare_subscriber(keys.alive("dht", "*"), lambda x: up.add(str(x.key_expr)), history=True)
            end = time.monotonic() + 120
            while len(up) < nodes and time.monotonic() < end:
                time.sleep(0.1)
            ls.undeclare()
            print(f"bench ledger: DHT of {len(up)} nodes, {gets} gets ...", file=sys.stderr, flush=True)
            writer = DHTNode(s, keys, Ed25519PrivateKey.generate())
            reader_s = zenoh.open(client_config([ep]))
            reader = DHTNode(reader_s, keys, Ed25519PrivateKey.generate())
            ids = node_ids(3, nodes)
            writer.bootstrap([ids[0]], retry_s=5.0)
            reader.bootstrap([ids[1]], retry_s=5.0)
            owner = Ed25519PrivateKey.generate()
            recs = [sign(owner, f"audit record {k}".encode() * 20, 1, f"event-{k}".encode()) for k in range(gets)]
            replicas = [writer.put(r) for r in recs]
            times, rounds, found = [], [], 0
            for r in recs:
                reader.lookup_rounds.clear()
                t = time.perf_counter()
                got = reader.get(r.key)
                times.append((time.perf_counter() - t) * 1000.0)
                rounds.append(max(reader.lookup_rounds))
                found += got == r
            stats = dict(reader.stats)
            writer.close()
            reader.close()
            reader_s.close()
    finally:
        stop_processes(procs)
    bound = math.ceil(math.log2(nodes))
    return {"nodes": nodes, "hosts": math.ceil(nodes / per_host), "gets": gets, "found": found,
            "replicas_per_put": percentiles(replicas), "get_ms": percentiles(times), "lookup_rounds": percentiles(rounds),
            "max_rounds": max(rounds), "rounds_bound_ceil_log2_n": bound, "reader_stats": stats}


def ledger(out_dir: str, peers: int = 7, transactions: int = 200, interval_ms: float = 20.0,
           dht_nodes: int = 64, audit_events: int = 200, gossip_sweep: bool = False, audit_repeats: int = 3) -> dict:
    """Layer 3 on loopback: consensus latency (submission to final order at every honest
    peer) clean, with one crashed peer, with one forking peer and with 10 % packet loss;
    DHT get latency and lookup rounds with 64 nodes; audit overhead per logged event
    against the blockchain-logging baseline; ZK range-proof timing."""
    tmp = Path(tempfile.mkdtemp(prefix="hfgat-ledger-"))
    try:
        conditions = [consensus_condition(tmp, peers, transactions, interval_ms, "clean"),
                      consensus_condition(tmp, peers, transactions, interval_ms, "crashed_1", crash=peers - 2),
                      consensus_condition(tmp, peers, transactions, interval_ms, "forking_1", fork=peers - 1),
                      consensus_condition(tmp, peers, transactions, interval_ms, "crashed_1_forking_1", crash=peers - 2,
                                 fork=peers - 1),
                      consensus_condition(tmp, peers, transactions, interval_ms, "loss_10_percent", loss_percent=10.0),
                      # as in a run: a decision now and then into an idle network (3 s apart)
                      consensus_condition(tmp, peers, 8, 3000.0, "sporadic"),
                      # the baseline gossip, for comparison
                      consensus_condition(tmp, peers, transactions, interval_ms, "clean_push_gossip", peer_cfg={"gossip": "push"})]
        dht = _dht(tmp, dht_nodes, 100)
        audit = audit_repeated(tmp, peers, audit_events, audit_repeats)
        print("bench ledger: consensus model (in-process gossip) ...", file=sys.stderr, flush=True)
        model = consensus_model(peers)
        sweep = []
        for cfg in ({"relay_stall_ms": 4}, {"relay_stall_ms": 20}, {"gossip": "push", "busy_gossip_ms": 3},
                    {"gossip": "push", "busy_gossip_ms": 10}) if gossip_sweep else ():
            r = consensus_condition(tmp, peers, transactions, interval_ms, "sweep", peer_cfg=cfg)
            sweep.append({**cfg, "consensus_latency_ms": r["consensus_latency_ms"],
                          "ordered_at_every_honest_peer": r["ordered_at_every_honest_peer"],
                          "orders_agree": r["orders_agree"], "relay_counts": r["relay_counts"]})
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    prove, verify = [], []
    for v in range(20):
        t0 = time.perf_counter()
        p, _ = prove_at_most("altitude_dm", 1000 + v, 1500, 16, b"bench")
        t1 = time.perf_counter()
        verify_at_most(p, b"bench")
        verify.append((time.perf_counter() - t1) * 1e3)
        prove.append((t1 - t0) * 1e3)
    clean = conditions[0]["consensus_latency_ms"]
    p50_met, p95_met = consensus_met(clean["p50"], clean["p95"])
    doc = {"benchmark": "ledger", "peers": peers, "decisions": transactions, "interval_ms": interval_ms,
           "consensus": conditions, "consensus_model": model, "dht": dht, "audit_overhead": audit,
           **({"gossip_sweep": sweep} if sweep else {}),
           "range_proof_16_bit_ms": {"prove": percentiles(prove), "verify": percentiles(verify),
                                     "bytes": len(p.to_bytes())},
           "targets": {
               "consensus_clean_p50_at_most_30_ms": p50_met,
               "consensus_clean_p95_at_most_50_ms": p95_met,
               "dht_get_p95_at_most_20_ms": (dht["get_ms"]["p95"] or 1e9) <= 20.0,
               "dht_lookups_within_ceil_log2_n_rounds": dht["max_rounds"] <= dht["rounds_bound_ceil_log2_n"],
               "audit_bytes_at_least_85_percent_below_blockchain": (audit["reduction"]["bytes"] or 0) >= 0.85,
               "audit_cpu_at_least_85_percent_below_blockchain": (audit["reduction"]["cpu"] or 0) >= 0.85,
               "range_proof_prove_and_verify_at_most_15_ms": max(percentiles(prove)["p95"], percentiles(verify)["p95"]) <= 15.0,
           }}
    return write_results(doc, Path(out_dir), "ledger", _ledger_figure)


def _ledger_figure(doc: dict, path: Path) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(11, 3.8))
    rows = [c for c in doc["consensus"] if "consensus_latency_ms" in c]
    names = [c["condition"].replace("_", " ") for c in rows]
    x = range(len(rows))
    ax[0].bar([i - 0.2 for i in x], [c["consensus_latency_ms"]["p50"] or 0 for c in rows], 0.4, label="p50")
    ax[0].bar([i + 0.2 for i in x], [c["consensus_latency_ms"]["p95"] or 0 for c in rows], 0.4, label="p95")
    latency_target_lines(ax[0])
    ax[0].set_xticks(list(x), names, rotation=20, fontsize=8)
    ax[0].set(ylabel="ms (log)", yscale="log", title=f"consensus latency, {doc['peers']} peers")
    ax[0].legend(fontsize=8)
    pe = doc["audit_overhead"]["per_event"]
    modes = [m for m in ("hfgat", "blockchain", "blockchain_push") if m in pe]
    colors = {"hfgat": "tab:blue", "blockchain": "tab:gray", "blockchain_push": "silver"}
    labels = {"hfgat": "HF-GAT", "blockchain": "blockchain", "blockchain_push": "blockchain\npush gossip"}
    k = len(modes)
    ax[1].bar(range(k), [pe[m].get("bytes", pe[m].get("bytes_sent", 0)) / 1000 for m in modes],
              color=[colors[m] for m in modes])
    ax2 = ax[1].twinx()
    ax2.bar(range(k + 1, 2 * k + 1), [pe[m]["cpu_ms"] for m in modes], color=[colors[m] for m in modes])
    ax[1].set_xticks(list(range(k)) + list(range(k + 1, 2 * k + 1)),
                     [f"{labels[m]}\nkB" for m in modes] + [f"{labels[m]}\nCPU ms" for m in modes], fontsize=7)
    ax[1].set(ylabel="kB on the wire per logged event", title="audit overhead per logged event")
    ax2.set_ylabel("CPU ms per logged event")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
