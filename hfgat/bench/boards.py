"""A swarm across hosts without containers (``hfgat bench boards``): the router, the world
and the regional servers on the base station (this network namespace), the UAVs on
boards, each board its own network namespace joined to the base by a veth pair with a
token-bucket bandwidth limit, one board also losing packets to nftables. Every process is
started alone with its enrolled identity (``hfgat router``, ``world``, ``region``,
``uav``), over mutual TLS with the routers' access control. Namespaces, qdiscs and
nftables tables are removed afterwards, also on failure or Ctrl-C."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from contextlib import ExitStack
from pathlib import Path

from .. import netfault
from ..proc import child_env, stop_processes
from ..zconf import free_port, wait_port
from .harness import ROOT, write_results


def _cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "hfgat", *args]


def run_boards(out: Path, boards: int = 3, uavs_per_board: int = 2, kbit: int = 2000, loss_percent: float = 5.0,
               duration: float = 20.0, scenario: str = "crossing", name: str = "boards") -> dict:
    """One mission across ``boards`` boards; its results with each board's traffic."""
    why = netfault.available()
    if why:
        raise netfault.NetFaultError(why)
    import tempfile

    n = boards * uavs_per_board
    # the enrolment (private keys among it) and the processes' files live only for the run
    tmp = tempfile.TemporaryDirectory(prefix="hfgat-boards-")
    work = Path(tmp.name)
    logs = open(work / "processes.log", "wb")
    procs: list[subprocess.Popen] = []
    with ExitStack() as stack:
        hosts = [stack.enter_context(netfault.host(100 + b)) for b in range(boards)]
        for h in hosts:
            stack.enter_context(netfault.rate_limit(h, kbit))
        if loss_percent:
            stack.enter_context(netfault.ingress_loss(loss_percent, ns=hosts[-1].ns))
        gateways = ",".join(h.gateway for h in hosts)
        subprocess.run(_cmd("enroll", "--run", "boards", "--uavs", str(n), "--regions", "1", "--router-hosts",
                            f"127.0.0.1,{gateways}", "--out", str(work / "dep")), cwd=ROOT, check=True,
                       capture_output=True, env=child_env())
        port = free_port("0.0.0.0")
        env = child_env()

        def start(*args: str, ns: netfault.Host | None = None) -> subprocess.Popen:
            argv = _cmd(*args)
            p = subprocess.Popen(ns.cmd(*argv) if ns else argv, cwd=ROOT, stdout=logs, stderr=subprocess.STDOUT,
                                 env=env, start_new_session=True)
            procs.append(p)
            return p

        try:
            start("router", "--listen", f"tls/0.0.0.0:{port}", "--identity", str(work / "dep" / "router-0"))
            wait_port("127.0.0.1", port, 20)
            base = ["--scenario", scenario]
            world = start("world", "--connect", f"tls/127.0.0.1:{port}", "--identity", str(work / "dep" / "world"),
                          "--duration", str(duration), "--out", str(work / "world"), "--wait-s", "180", *base)
            for k in (0, 1):
                start("region", "--connect", f"tls/127.0.0.1:{port}", "--region", "0", "--index", str(k),
                      "--identity", str(work / "dep" / f"region-0-{k}"), "--out", str(work / "regions"), *base)
            before = [h.traffic() for h in hosts]
            for u in range(n):
                h = hosts[u // uavs_per_board]
                start("uav", "--id", str(u), "--connect", f"tls/{h.gateway}:{port}",
                      "--identity", str(work / "dep" / f"uav-{u}"), *base, ns=h)
            print(f"bench boards: {n} UAVs on {boards} boards ({kbit} kbit/s each, {loss_percent:g} % loss on the "
                  f"last), the mission runs ...", file=sys.stderr, flush=True)
            t0 = time.monotonic()
            code = world.wait(timeout=600 + 30 * duration)
            wall = time.monotonic() - t0
            after = [h.traffic() for h in hosts]
            # after a world that failed, the others wait for a mission that never comes
            ended = time.monotonic() + (30 if code == 0 else 0)
            while time.monotonic() < ended and any(p.poll() is None for p in procs[1:]):
                time.sleep(0.2)
            exits = {"world": code, "others": [p.poll() for p in procs[2:]]}
        finally:
            stop_processes(procs)
            logs.close()
    gathered = work / "world" / "results.json"
    res = json.loads(gathered.read_text()) if code == 0 and gathered.exists() else {}
    tmp.cleanup()
    traffic = [{"board": b, "uavs": list(range(b * uavs_per_board, (b + 1) * uavs_per_board)),
                "loss_percent": loss_percent if b == boards - 1 else 0.0, "rate_kbit": kbit,
                **{k: after[b][k] - before[b][k] for k in after[b]},
                "bytes_per_s": round((after[b]["sent_bytes"] + after[b]["received_bytes"]
                                      - before[b]["sent_bytes"] - before[b]["received_bytes"]) / max(wall, 1e-9))}
               for b in range(boards)]
    doc = {"benchmark": "boards", "boards": boards, "uavs": n, "scenario": scenario, "duration_s": duration,
           "wall_s": round(wall, 2), "exit_codes": exits, "board_traffic": traffic,
           "world": {k: res.get(k) for k in ("end_reason", "collision_rate", "success_rate", "ticks",
                                             "observations_published", "observations_answered",
                                             "decision_latency_ms", "missed_deadlines", "reports",
                                             "uav_cpu_ms_per_decision")},
           "targets": {"collision_free": res.get("collision_rate") == 0.0,
                       "every_observation_answered": bool(res) and res.get("observations_answered")
                       == res.get("observations_published"),
                       "every_process_ended_by_itself": code == 0 and all(c == 0 for c in exits["others"]),
                       "every_report_gathered": bool(res) and res["reports"]["received"] == n + 2
                       and not res["reports"]["missing"]},
           "method": "per-role processes (hfgat router/world/region on the base station, hfgat uav in each board's "
                     "network namespace), mutual TLS and access control; a board's traffic is its veth pair's "
                     "counters from before the UAVs started to the mission's end"}
    return write_results(doc, out, name, _figure)


def _figure(doc: dict, path: Path) -> None:
    from ..figures import pyplot

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.2))
    t = doc["board_traffic"]
    xs = [f"board {b['board']}" + (f"\n{b['loss_percent']:g} % loss" if b["loss_percent"] else "") for b in t]
    ax.bar(xs, [b["sent_bytes"] / 1e3 for b in t], label="sent")
    ax.bar(xs, [b["received_bytes"] / 1e3 for b in t], bottom=[b["sent_bytes"] / 1e3 for b in t], label="received")
    ax.set_ylabel("kB over the mission")
    ax.set_title(f"{doc['uavs']} UAVs on {doc['boards']} boards, {t[0]['rate_kbit']} kbit/s links")
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
