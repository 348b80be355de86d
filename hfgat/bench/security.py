"""What security costs (``hfgat bench security``): per message, a round trip and a burst
of puts between two clients through one router, on plain TCP, on mutual TLS, and on
mutual TLS with the deployment's access control; per decision, the same lockstep
missions with and without ``--secure`` (agent CPU per decision and end-to-end latency).
Configurations alternate, so that the machine's drift falls on each alike."""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ..keys import Keys
from ..proc import child_env, stop_processes
from ..run_options import RunOptions
from ..stats import percentiles
from ..zconf import client_config, free_port, wait_port
from .harness import ROOT, fly, write_results

MODES = ("tcp", "tls", "tls+acl")


def _router(mode: str, dep: Path) -> tuple[subprocess.Popen, str]:
    from ..pki import Deployment

    port = free_port()
    args = [sys.executable, "-m", "hfgat.router", "--listen", f"{'tcp' if mode == 'tcp' else 'tls'}/127.0.0.1:{port}"]
    if mode == "tcp":
        args += ["--run", Deployment.from_json((dep / "deployment.json").read_text()).run]
    else:
        args += ["--identity", str(dep / "router-0")]
    if mode == "tls":
        args.append("--no-access-control")
    p = subprocess.Popen(args, cwd=ROOT, env=child_env(), start_new_session=True)
    wait_port("127.0.0.1", port, 20)
    return p, args[4]


def _messages(mode: str, dep: Path, rounds: int, burst: int, size: int) -> dict:
    """Round trips uav-3 -> world -> uav-3 (act, then obs) and one burst of puts."""
    import zenoh

    from ..pki import Deployment, load_identity

    p, ep = _router(mode, dep)
    k = Keys(Deployment.from_json((dep / "deployment.json").read_text()).run)
    ident = (lambda cn: None) if mode == "tcp" else (lambda cn: load_identity(dep / cn))
    try:
        with zenoh.open(client_config([ep], ident("world"))) as w, zenoh.open(client_config([ep], ident("uav-3"))) as u:
            got, rtt, t_burst = [], [], None
            echo = w.declare_publisher(k.obs(3), congestion_control=zenoh.CongestionControl.BLOCK)
            w.declare_subscriber(k.act(3), lambda s: echo.put(s.payload.to_bytes()))
            u.declare_subscriber(k.obs(3), lambda s: got.append(time.perf_counter()))
            act = u.declare_publisher(k.act(3), congestion_control=zenoh.CongestionControl.BLOCK)
            time.sleep(0.5)
            payload = bytes(size)
            for _ in range(rounds):
                n, t = len(got), time.perf_counter()
                act.put(payload)
                while len(got) == n and time.perf_counter() - t < 2.0:
                    time.sleep(0.00002)
                if len(got) > n:
                    rtt.append((got[-1] - t) * 1e3)
            n, t = len(got), time.perf_counter()
            for _ in range(burst):
                act.put(payload)
            while len(got) < n + burst and time.perf_counter() - t < 30.0:
                time.sleep(0.001)
            t_burst = time.perf_counter() - t
            delivered = len(got) - n
    finally:
        stop_processes([p])
    return {"mode": mode, "round_trip_ms": percentiles(rtt), "lost_round_trips": rounds - len(rtt),
            "burst_us_per_message": round(t_burst / max(delivered, 1) * 1e6, 2), "burst_delivered": delivered}


def _mission(secure: bool, tmp: Path, i: int, uavs: int, duration: float) -> dict:
    out = tmp / f"mission-{'secure' if secure else 'open'}-{i}"
    res = fly(RunOptions("crossing", uavs, duration, 1, "lockstep", True, str(out), quiet=True, figures=False,
                              secure=secure))
    lat = res["decision_latency_ms"]
    return {"secure": secure, "uav_cpu_ms_per_decision": res.get("uav_cpu_ms_per_decision"),
            "agent_compute_ms": lat["agent_compute"], "end_to_end_ms": lat["end_to_end"],
            "bytes_per_uav_per_s": res["bytes_per_uav_per_s"], "collision_rate": res["collision_rate"],
            "end_reason": res["end_reason"]}


def security(out_dir: str, rounds: int = 1000, burst: int = 5000, size: int = 200, repeats: int = 2,
             uavs: int = 10, duration: float = 20.0, name: str = "security") -> dict:
    from ..enroll import enroll

    out = Path(out_dir)
    with tempfile.TemporaryDirectory(prefix="hfgat-security-") as td:
        tmp = Path(td)
        enroll(str(tmp / "dep"), "sec", uavs=8)
        msgs = {m: [] for m in MODES}
        for r in range(repeats):
            for m in (MODES if r % 2 == 0 else MODES[::-1]):
                print(f"bench security: messages over {m}, repeat {r + 1}/{repeats} ...", file=sys.stderr, flush=True)
                msgs[m].append(_messages(m, tmp / "dep", rounds, burst, size))
        missions = {False: [], True: []}
        for r in range(repeats):
            for secure in ((False, True) if r % 2 == 0 else (True, False)):
                print(f"bench security: {uavs}-UAV mission, {'secure' if secure else 'open'}, repeat {r + 1}/{repeats}"
                      " ...", file=sys.stderr, flush=True)
                missions[secure].append(_mission(secure, tmp, r, uavs, duration))

    def med(rows, f):
        v = [f(x) for x in rows if f(x) is not None]
        return round(float(np.median(v)), 4) if v else None

    per_msg = {m: {"round_trip_p50_ms": med(rows, lambda x: x["round_trip_ms"]["p50"]),
                   "round_trip_p95_ms": med(rows, lambda x: x["round_trip_ms"]["p95"]),
                   "burst_us_per_message": med(rows, lambda x: x["burst_us_per_message"])} for m, rows in msgs.items()}
    per_dec = {("secure" if s else "open"): {"uav_cpu_ms_per_decision": med(rows, lambda x: x["uav_cpu_ms_per_decision"]),
                                             "agent_compute_p95_ms": med(rows, lambda x: x["agent_compute_ms"]["p95"]),
                                             "end_to_end_p50_ms": med(rows, lambda x: x["end_to_end_ms"]["p50"]),
                                             "end_to_end_p95_ms": med(rows, lambda x: x["end_to_end_ms"]["p95"])}
               for s, rows in missions.items()}

    def ratio(a, b):
        return round(a / b, 3) if a is not None and b else None

    doc = {"benchmark": "security", "message_bytes": size, "round_trips": rounds, "burst": burst, "repeats": repeats,
           "mission": {"scenario": "crossing", "uavs": uavs, "duration_s": duration, "clock": "lockstep"},
           "per_message": per_msg, "per_decision": per_dec, "runs": {"messages": msgs,
                                                                     "missions": {"open": missions[False],
                                                                                  "secure": missions[True]}},
           "targets": {"round_trip_p50_tls_acl_over_tcp": ratio(per_msg["tls+acl"]["round_trip_p50_ms"],
                                                                per_msg["tcp"]["round_trip_p50_ms"]),
                       "burst_tls_acl_over_tcp": ratio(per_msg["tls+acl"]["burst_us_per_message"],
                                                       per_msg["tcp"]["burst_us_per_message"]),
                       "uav_cpu_per_decision_secure_over_open": ratio(per_dec["secure"]["uav_cpu_ms_per_decision"],
                                                                      per_dec["open"]["uav_cpu_ms_per_decision"]),
                       "end_to_end_p50_secure_over_open": ratio(per_dec["secure"]["end_to_end_p50_ms"],
                                                                per_dec["open"]["end_to_end_p50_ms"])},
           "method": "medians over repeats; configurations alternate within each repeat; the round trip is a UAV's "
                     "action answered by the world's observation through one router (two links each way)"}
    return write_results(doc, out, name, _figure)


def _figure(doc: dict, path: Path) -> None:
    from ..figures import pyplot

    plt = pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(8, 3.2))
    pm = doc["per_message"]
    a.bar(list(pm), [pm[m]["round_trip_p50_ms"] or 0 for m in pm], label="p50")
    a.bar(list(pm), [(pm[m]["round_trip_p95_ms"] or 0) - (pm[m]["round_trip_p50_ms"] or 0) for m in pm],
          bottom=[pm[m]["round_trip_p50_ms"] or 0 for m in pm], label="to p95", alpha=0.6)
    a.set_ylabel("round trip via router, ms")
    a.set_title(f"{doc['message_bytes']} B messages")
    a.legend()
    pd = doc["per_decision"]
    keys = ["uav_cpu_ms_per_decision", "end_to_end_p50_ms"]
    xs = np.arange(len(keys))
    for j, mode in enumerate(pd):
        b.bar(xs + 0.38 * j, [pd[mode][k] or 0 for k in keys], 0.38, label=mode)
    b.set_xticks(xs + 0.19, ["UAV CPU / decision", "end-to-end p50"])
    b.set_ylabel("ms")
    b.set_title(f"{doc['mission']['uavs']}-UAV lockstep missions")
    b.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
