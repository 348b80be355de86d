"""The audit path's overhead against blockchain logging: bytes and CPU per logged critical
event beyond an idle network (``bench ledger``'s comparison, repeated on fresh networks),
at several numbers of peers and tree-head intervals (``bench ledger-audit``)."""

from __future__ import annotations

import math
import random
import sys
import tempfile
import time
from pathlib import Path

import msgpack
import zenoh

from compliance.entry import critical_event
from hfgat import records
from ledger.audit import audit_salt, build_log
from hfgat.dht_wire import record_to_wire
from ledger.peer import STH_INTERVAL_S

from ..figures import pyplot
from ..identity import peer_key, uav_key
from ..keys import Keys
from ..stats import percentiles
from ..zconf import client_config
from .harness import mean_of, proc_cpu_s, tcp_bytes_at_port, write_results
from .peernet import PeerNet, wait_alive


def _audit_submissions(events: int) -> list[bytes]:
    """The critical-event submissions every audit run replays (signed, with their proofs)."""
    return [critical_event(uav_key(1, u), u, 1.0 + u, "reflexive", 40.0 + u % 50, 7.5, 400.0, 15.0)
            for u in range(events)]


def _audit_mode(tmp: Path, peers: int, mode: str, subs: list[bytes], sth_interval_s: float | None = None) -> dict:
    """One fresh network of ``peers`` peers taking ``subs`` 50 ms apart (``mode`` hfgat:
    each to one peer's audit log; blockchain: each through consensus; idle, idle_push:
    nothing; a _push suffix: push gossip), and what it spent from the first submission
    on. ``sth_interval_s``: the peers' tree-head interval (None: their default)."""
    run = f"ba{mode.replace('_', '')}" + ("" if sth_interval_s is None else f"s{round(sth_interval_s * 1000)}")
    extra = ({"gossip": "push"} if mode.endswith("_push") else {}) | (
        {} if sth_interval_s is None else {"sth_interval_s": sth_interval_s})
    net = PeerNet(peers, run, tmp, extra={i: extra for i in range(peers)})
    t0 = None
    try:
        keys = Keys(run)
        with zenoh.open(client_config([net.client_ep])) as s:
            wait_alive(s, keys, peers)
            time.sleep(2.0)
            rng = random.Random(1)
            at = "" if sth_interval_s is None else f" (tree heads every {sth_interval_s:g} s)"
            print(f"bench ledger: audit overhead, {mode}{at}: {len(subs)} critical events ...", file=sys.stderr, flush=True)
            # CPU from here on, read from the kernel: the peers' start-up (imports,
            # bytecode compilation) varies by a second between runs, i.e. by more
            # than the difference being measured
            pids = [p.pid for p in net.peer_procs.values()]
            cpu0 = proc_cpu_s(pids)
            router0 = proc_cpu_s([net.procs[0].pid])
            # what the network carries, at the router that every message crosses: the
            # TCP bytes it receives (every message sent, once) and sends (every
            # delivery, once per receiver), with Zenoh's framing; the processes' own counts
            # above see a publication to six peers once and six queries six times
            wire0 = tcp_bytes_at_port(net.port)
            t0 = time.monotonic()
            client_bytes = 0
            if not mode.startswith("idle"):
                for raw in subs:
                    key = (keys.ledger_store(rng.randrange(peers)) if mode == "hfgat"
                           else keys.ledger_submit(rng.randrange(peers)))
                    payload = raw if mode == "hfgat" else b"chain " + raw
                    client_bytes += len(payload)
                    s.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
                    time.sleep(0.05)
            # let it finish: what the pipeline needs to log everything (bounded)
            time.sleep(12.0 + (sth_interval_s or 0.0))
            wall = time.monotonic() - t0
            cpu = proc_cpu_s(pids) - cpu0
            router_cpu = proc_cpu_s([net.procs[0].pid]) - router0
            wire1 = tcp_bytes_at_port(net.port)
    finally:
        net.close()
    res = net.results()
    sent = sum(sum(r["bytes_sent"].values()) + r["dht"]["bytes_out"] for r in res) + client_bytes
    return {"mode": mode, "wall_s": round(wall, 2), "bytes": sent, "cpu_s": round(cpu, 3),
            "router_cpu_s": round(router_cpu, 3),
            "wire_bytes": ({"into_router": wire1[0] - wire0[0], "out_of_router": wire1[1] - wire0[1]}
                           if wire0 and wire1 else None),
            "cpu_s_with_startup": round(sum(r["cpu_s"] for r in res), 3),
            "logged": [r["audit"]["logged"] for r in res], "audit_records_stored": sum(r["audit"]["audit_records_stored"] for r in res),
            "record_delay_ms": percentiles([d for r in res for d in r["audit"].get("record_delays_ms", [])]),
            "chain_blocks": [r["chain"]["blocks"] for r in res],
            "bytes_by_kind": {k: sum(r["bytes_sent"].get(k, 0) for r in res) for k in ("gossip", "ordered", "sth")}
            | {"dht": sum(r["dht"]["bytes_out"] for r in res), "client": client_bytes}}


def _audit_per_event(row: dict, base: dict, events: int) -> dict:
    """What ``row``'s network spent per event beyond the idle network ``base`` (scaled to
    the same wall time)."""
    scale = row["wall_s"] / base["wall_s"]

    def diff(f):
        return (f(row) - f(base) * scale) / events

    got = {"bytes_sent": round(diff(lambda r: r["bytes"]), 1),
           "cpu_ms_peers": round(diff(lambda r: r["cpu_s"]) * 1000.0, 3)}
    got["cpu_ms"] = round(got["cpu_ms_peers"] + diff(lambda r: r["router_cpu_s"]) * 1000.0, 3)
    if row["wire_bytes"] and base["wire_bytes"]:
        got["bytes"] = round(diff(lambda r: r["wire_bytes"]["into_router"] + r["wire_bytes"]["out_of_router"]), 1)
    return got


def _audit_reduction(a: dict, b: dict) -> dict:
    return {what: round(1 - a[k] / b[k], 4) if k in a and k in b and b[k] > 0 else None
            for what, k in (("bytes", "bytes"), ("cpu", "cpu_ms"), ("bytes_sent", "bytes_sent"),
                            ("cpu_peers", "cpu_ms_peers"))}


def _audit_bytes_floor(subs: list[bytes], peers: int) -> dict:
    """What an audit path that keeps whole records at every peer (as a DHT of k = 20 does
    with 4-10 peers) must put through the router per event, from the records this code
    makes of ``subs``. The floor: every peer must receive the UAV's proofs and signature
    (the submission) at least once, and they enter the router at least once: (peers + 1)
    x the submission, whatever the protocol. This design's own minimum: the submission in
    and out (to its peer), then the stored record (the submission, its inclusion path, the
    tree head co-signed by the fewest witnesses that make it valid, 2/3, as a signed DHT
    record) in once and out to every other peer: 2 x submission + peers x record. Neither
    counts framing, RPC envelopes, replies or tree-head traffic."""
    per_log = max(1, len(subs) // peers)
    entries = []
    for raw in subs:
        m = msgpack.unpackb(raw, raw=False)
        entries.append((m["uav"], uav_key(1, m["uav"]), m["event"], m["proof"]))
    signers = math.ceil(2 * peers / 3)
    keys = [peer_key(1, i) for i in range(peers)]
    stored = []
    for b0 in range(0, len(entries), per_log):
        for rec in build_log(entries[b0:b0 + per_log], keys, signers=signers):
            dht = records.sign(keys[0], rec.to_bytes(), rec.tree_size, audit_salt(rec.proof))
            stored.append(len(msgpack.packb(record_to_wire(dht))))
    sub_b = sum(len(x) for x in subs) / len(subs)
    rec_b = sum(stored) / len(stored)
    return {"submission_bytes": round(sub_b, 1), "stored_record_bytes": round(rec_b, 1),
            "cosigners": signers, "entries_per_log": per_log,
            "bytes_per_event": round((peers + 1) * sub_b, 1),
            "counted": "(peers + 1) x submission: every peer receives the proofs and signature once, and they "
                       "enter the router once; no framing, envelopes, replies or tree heads",
            "this_design_bytes_per_event": round(2 * sub_b + peers * rec_b, 1),
            "this_design_counted": "2 x submission (into and out of the router) + peers x stored record (in "
                                   "once, out to every other peer)"}


def _audit_overhead(tmp: Path, peers: int, subs: list[bytes], push: bool = True) -> dict:
    """Bytes sent and CPU per logged critical event: HF-GAT (the record to one peer, into
    that peer's log, tree heads co-signed by the other peers as witnesses, the audit
    record in the DHT; no consensus) and
    blockchain logging (the whole record through consensus, checked and chained by every
    peer), on fresh 7-peer networks, minus what an idle network of the same size spends
    in the same time. CPU is counted from the first submission on (start-up excluded).
    ``push``: also blockchain logging on push gossip (and its idle network)."""
    events = len(subs)
    idle, hf, bc = (_audit_mode(tmp, peers, m, subs) for m in ("idle", "hfgat", "blockchain"))
    idle_push, bc_push = ((_audit_mode(tmp, peers, "idle_push", subs), _audit_mode(tmp, peers, "blockchain_push", subs))
                          if push else (None, None))
    a, b = _audit_per_event(hf, idle, events), _audit_per_event(bc, idle, events)
    doc = {"peers": peers, "events": events, "idle": idle, "hfgat": hf, "blockchain": bc,
           "per_event": {"hfgat": a, "blockchain": b}, "reduction": _audit_reduction(a, b),
           "complete": {"hfgat": sum(hf["logged"]) == events and hf["audit_records_stored"] == events,
                        "blockchain": all(x == events for x in bc["chain_blocks"])}}
    if push:
        bp = _audit_per_event(bc_push, idle_push, events)
        doc.update({"idle_push": idle_push, "blockchain_push": bc_push,
                    "reduction_vs_push_gossip_blockchain": _audit_reduction(a, bp)})
        doc["per_event"]["blockchain_push"] = bp
        doc["complete"]["blockchain_push"] = all(x == events for x in bc_push["chain_blocks"])
    return doc


def audit_repeated(tmp: Path, peers: int, events: int, repeats: int, push: bool = True) -> dict:
    """The audit-overhead comparison ``repeats`` times on fresh networks. Each per-event
    CPU figure is a difference against an idle network measured in its own run, which
    moves by a few tenths of a core between runs (1-2 ms per event): the targets are
    judged on the means over the runs, and every run is kept."""
    subs = _audit_submissions(events)
    runs = [_audit_overhead(tmp, peers, subs, push) for _ in range(repeats)]
    modes = ("hfgat", "blockchain", "blockchain_push") if push else ("hfgat", "blockchain")

    def mean(mode: str, what: str) -> float:
        return round(sum(r["per_event"][mode][what] for r in runs) / len(runs), 3)

    what = [k for k in ("bytes", "cpu_ms", "bytes_sent", "cpu_ms_peers") if all(k in r["per_event"]["hfgat"] for r in runs)]
    pe = {m: {k: mean(m, k) for k in what} for m in modes}

    floor = _audit_bytes_floor(subs, peers)
    if "bytes" in what and pe["blockchain"]["bytes"] > 0:
        floor["reduction_at_most"] = round(1 - floor["bytes_per_event"] / pe["blockchain"]["bytes"], 4)
        floor["this_design_reduction_at_most"] = round(1 - floor["this_design_bytes_per_event"]
                                                       / pe["blockchain"]["bytes"], 4)
    return {"peers": peers, "events": events, "repeats": repeats, "runs": runs, "per_event": pe,
            "bytes_floor_whole_records_at_every_peer": floor,
            "baseline": "blockchain logging over the ledger's default (relay) gossip: the targets are judged on it",
            "measures": {"bytes": "TCP bytes through the router (received plus sent, from the kernel's tcp_info): "
                                  "what the network carries, every delivery counted; the targets are judged on it",
                         "bytes_sent": "payload bytes the processes hand to Zenoh (one publication to six "
                                       "peers counts once)",
                         "cpu_ms": "CPU of the peers and of the router they all talk through (the targets)",
                         "cpu_ms_peers": "CPU of the peers alone"},
            "reduction": _audit_reduction(pe["hfgat"], pe["blockchain"]),
            **({"reduction_vs_push_gossip_blockchain": _audit_reduction(pe["hfgat"], pe["blockchain_push"])}
               if push else {}),
            "reduction_per_run": [r["reduction"] for r in runs],
            "complete": {m: all(r["complete"][m] for r in runs) for m in modes}}


def ledger_audit_sweep(out_dir: str, peer_counts: tuple[int, ...] = (4, 7, 10), events: int = 200,
                       repeats: int = 2, name: str = "ledger-audit-peers") -> dict:
    """The audit-overhead comparison (HF-GAT's audit log against blockchain logging on
    the same relay gossip) at several numbers of ledger peers. With fewer peers than
    the DHT's k = 20, an audit record is stored at every peer, as blockchain logging
    delivers every record to every peer: the audit path saves the consensus traffic
    only, and each added peer is one more copy of every record. The issue's target is
    judged in ``bench ledger`` (7 peers); this says how the reduction moves with the
    number of peers."""
    t0 = time.monotonic()
    rows = []
    with tempfile.TemporaryDirectory(prefix="hfgat-ledger-", ignore_cleanup_errors=True) as d:
        tmp = Path(d)
        for n in peer_counts:
            print(f"bench ledger-audit: {n} peers ...", file=sys.stderr, flush=True)
            r = audit_repeated(tmp, n, events, repeats, push=False)
            rows.append({"peers": n, "per_event": r["per_event"], "reduction": r["reduction"],
                         "bytes_floor": r["bytes_floor_whole_records_at_every_peer"],
                         "reduction_per_run": r["reduction_per_run"], "complete": r["complete"], "runs": r["runs"]})
    doc = {"benchmark": "ledger-audit-peers", "events": events, "repeats": repeats, "dht_k": 20,
           "measures": "per logged event beyond an idle network of the same size; bytes: TCP bytes through the "
                       "router (received plus sent); cpu: peers and router (as bench ledger)",
           "rows": rows, "wall_s": round(time.monotonic() - t0, 1),
           "targets": {f"audit_bytes_at_least_85_percent_below_blockchain_{r['peers']}_peers":
                       (r["reduction"]["bytes"] or 0) >= 0.85 for r in rows}
           | {f"audit_cpu_at_least_85_percent_below_blockchain_{r['peers']}_peers":
              (r["reduction"]["cpu"] or 0) >= 0.85 for r in rows}}
    return write_results(doc, Path(out_dir), name, _audit_sweep_figure)


def ledger_audit_sth_sweep(out_dir: str, intervals: tuple[float, ...] = (0.5, 1.0, 2.0, 5.0), peers: int = 7,
                           events: int = 200, repeats: int = 2, name: str = "ledger-audit-sth") -> dict:
    """The audit path's overhead against blockchain logging at several tree-head
    intervals (``PeerConfig.sth_interval_s``), beside how long a critical event then
    waits for its audit record (intake at its peer to stored in the DHT). Each repeat: a
    fresh idle network, a fresh blockchain-logging network (neither depends on the
    interval: no entry, no tree head), then the audit path at each interval, interleaved.
    The issue's target is judged in ``bench ledger`` at the default interval; this says
    what the interval trades."""
    t0 = time.monotonic()
    subs = _audit_submissions(events)
    runs = []
    with tempfile.TemporaryDirectory(prefix="hfgat-ledger-", ignore_cleanup_errors=True) as d:
        tmp = Path(d)
        for i in range(repeats):
            print(f"bench ledger-audit: tree-head intervals, repeat {i + 1}/{repeats} ...", file=sys.stderr, flush=True)
            idle, bc = _audit_mode(tmp, peers, "idle", subs), _audit_mode(tmp, peers, "blockchain", subs)
            b = _audit_per_event(bc, idle, events)
            for x in intervals:
                hf = _audit_mode(tmp, peers, "hfgat", subs, x)
                a = _audit_per_event(hf, idle, events)
                runs.append({"repeat": i + 1, "sth_interval_s": x, "hfgat": a, "blockchain": b,
                             "reduction": _audit_reduction(a, b), "record_delay_ms": hf["record_delay_ms"],
                             "complete": sum(hf["logged"]) == events and hf["audit_records_stored"] == events})
    rows = []
    for x in intervals:
        mine = [r for r in runs if r["sth_interval_s"] == x]
        keys = [k for k in ("bytes", "cpu_ms") if all(k in r["hfgat"] and k in r["blockchain"] for r in mine)]
        pe = {m: {k: round(sum(r[m][k] for r in mine) / len(mine), 3) for k in keys} for m in ("hfgat", "blockchain")}
        red = _audit_reduction(pe["hfgat"], pe["blockchain"])
        rows.append({"sth_interval_s": x, "per_event": pe,
                     "reduction": {k: red[k] for k in ("bytes", "cpu") if red[k] is not None},
                     "record_delay_ms": {"p50_mean": mean_of(r["record_delay_ms"]["p50"] for r in mine),
                                         "p95_max": max((r["record_delay_ms"]["p95"] or 0) for r in mine)},
                     "complete": all(r["complete"] for r in mine)})
    doc = {"benchmark": "ledger-audit-sth", "peers": peers, "events": events, "repeats": repeats,
           "measures": "per logged event beyond an idle network (as bench ledger): bytes through the router, "
                       "CPU of the peers and the router; record delay: from a critical event's intake at its "
                       "peer to its audit record stored in the DHT (co-signed tree head and inclusion proof)",
           "default_sth_interval_s": STH_INTERVAL_S, "rows": rows, "runs": runs,
           "wall_s": round(time.monotonic() - t0, 1),
           "targets": {f"audit_{what}_at_least_85_percent_below_blockchain_at_{r['sth_interval_s']:g}_s":
                       (r["reduction"].get(what) or 0) >= 0.85 for r in rows for what in ("bytes", "cpu")}}
    return write_results(doc, Path(out_dir), name, _audit_sth_figure)


def _audit_sth_figure(doc: dict, path: Path) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    x = [r["sth_interval_s"] for r in doc["rows"]]
    for what, style in (("bytes", "o-"), ("cpu", "s-")):
        ax[0].plot(x, [100 * r["reduction"].get(what, 0) for r in doc["rows"]], style, label=what)
    ax[0].axhline(85, color="r", lw=0.8, ls="--", label="target 85 %")
    ax[0].axvline(doc["default_sth_interval_s"], color="grey", lw=0.8, ls=":", label="default interval")
    ax[0].set(xlabel="tree-head interval, s", ylabel="% below blockchain logging", xscale="log",
              title=f"audit overhead reduction, {doc['peers']} peers")
    ax[0].legend(fontsize=8)
    ax[1].plot(x, [r["record_delay_ms"]["p50_mean"] or 0 for r in doc["rows"]], "o-", label="p50")
    ax[1].plot(x, [r["record_delay_ms"]["p95_max"] or 0 for r in doc["rows"]], "s--", label="p95 (worst run)")
    ax[1].set(xlabel="tree-head interval, s", ylabel="ms", xscale="log",
              title="critical event to its audit record stored")
    ax[1].legend(fontsize=8)
    for a in ax:
        a.set_xticks(x, [f"{v:g}" for v in x])
        a.minorticks_off()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _audit_sweep_figure(doc: dict, path: Path) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    n = [r["peers"] for r in doc["rows"]]
    for mode, style in (("hfgat", "o-"), ("blockchain", "s--")):
        ax[0].plot(n, [r["per_event"][mode].get("bytes", 0) / 1000 for r in doc["rows"]], style, label=mode)
    if all("bytes_floor" in r for r in doc["rows"]):
        ax[0].plot(n, [r["bytes_floor"]["bytes_per_event"] / 1000 for r in doc["rows"]], ":", color="grey",
                   label="floor: every peer gets each submission")
        ax[0].plot(n, [0.15 * r["per_event"]["blockchain"].get("bytes", 0) / 1000 for r in doc["rows"]], "-.",
                   color="r", lw=0.8, label="target: 15 % of blockchain logging")
    ax[0].set(xlabel="ledger peers", ylabel="kB on the wire per logged event", yscale="log",
              title="bytes per logged event")
    ax[0].legend(fontsize=8)
    for what, style in (("bytes", "o-"), ("cpu", "s-")):
        ax[1].plot(n, [100 * (r["reduction"][what] or 0) for r in doc["rows"]], style, label=what)
    ax[1].axhline(85, color="r", lw=0.8, ls="--", label="target 85 %")
    ax[1].set(xlabel="ledger peers", ylabel="% below blockchain logging", title="audit overhead reduction")
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
