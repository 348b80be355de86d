"""Integration: regional servers and federated learning with real processes."""

import json
import os
import signal
import threading
import time

import pytest

from conftest import run_hfgat, start_background, wait_for, wait_started

pytestmark = pytest.mark.slow


def test_a_region_of_10_with_3_byzantine_rejects_them_far_more_often(tmp_path):
    out = tmp_path / "byz"
    # crossing: flows that last the 25 s (a swap of 10 is over in 10 s, 4 updates each)
    r = run_hfgat("run", "--scenario", "crossing", "--uavs", "10", "--duration", "25", "--seed", "1",
                  "--byzantine", "3", "--attack", "scale", "--out", str(out), "--no-figures")
    assert r.returncode == 0, r.stderr
    res = json.loads((out / "results.json").read_text())
    fl = res["federated"]
    assert len(fl["byzantine_uavs"]) == 3
    det = fl["detection"]
    assert det["byz_all"] > 5 and det["hon_all"] > 10
    assert det["byzantine_rejection_rate"] > 0.8
    assert det["byzantine_rejection_rate"] > 2 * det["honest_rejection_rate"]
    assert fl["epsilon_spent"]["max"] > 0
    assert fl["regions"][0]["threat"], "threat published over time"
    # no ledger peers: the server quarantines at once, and only UAVs that attacked
    quarantined = set(fl["regions"][0]["quarantine_effective"])
    assert quarantined and quarantined <= set(fl["byzantine_uavs"]), quarantined
    # the UAVs release at the epsilon of the threat they last heard, which the server allows
    assert fl["regions"][0]["policy_refused"] == 0
    why = {p["uav"]: p["rejected_why"] for p in fl["regions"][0]["per_uav"]}
    assert all(why[u].get("anomalous", 0) >= 5 for u in quarantined), why
    # the trimmed mean's trust region: the DP noise alone would carry the part about 1.4
    # from where it started in this mission; it ends within the radius
    from fedmath.aggregate import TRUST_RADIUS

    assert fl["trust_radius"] == TRUST_RADIUS
    assert fl["regions"][0]["model_version"] >= 3
    assert fl["regions"][0]["from_theta0"] <= TRUST_RADIUS + 1e-5, fl["regions"][0]["from_theta0"]


def test_killing_the_active_regional_server_hands_over_to_the_standby_within_2_s(tmp_path):
    import zenoh

    from hfgat import wire
    from hfgat.keys import Keys
    from hfgat.zconf import client_config

    out = tmp_path / "failover"
    p = start_background(out, "--scenario", "swap", "--uavs", "8", "--duration", "20", "--clock", "realtime")
    seen: list[tuple[float, str]] = []
    lock = threading.Lock()

    def on_threat(sample):
        try:
            m = wire.decode(sample.payload.to_bytes(), wire.Threat)
        except Exception:
            return
        with lock:
            seen.append((time.monotonic(), m.src))

    try:
        wait_started(p, out, 120)
        run = json.loads((out / "run.json").read_text())
        keys = Keys(run["run"])
        with zenoh.open(client_config(run["routers"][:1])) as s:
            sub = s.declare_subscriber(keys.threat(0), on_threat)
            wait_for(lambda: any(src == "region0.0" for _, src in seen), 10, "the active server's threat score")
            active = json.loads((out / "pids.json").read_text())["regions"]["0.0"]
            t_kill = time.monotonic()
            os.kill(active, signal.SIGKILL)
            wait_for(lambda: any(src == "region0.1" and t > t_kill for t, src in seen), 5, "the standby to publish")
            with lock:
                t_standby = min(t for t, src in seen if src == "region0.1" and t > t_kill)
                late_active = [t for t, src in seen if src == "region0.0" and t > t_kill + 0.1]
            sub.undeclare()
        assert t_standby - t_kill < 2.0
        assert not late_active
        _, stderr = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 0, stderr
    assert "regional server 0.0" in stderr
