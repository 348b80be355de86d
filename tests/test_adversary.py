"""One crafted message can do no more than a lie in its sender's own name (issue 18).

Each test runs a real swarm (`hfgat run`: routers, the world, UAV processes, regional
servers) and attacks it as an adversary on the bus would: a plain Zenoh client on the
run's router, with no keys, publishing messages that are valid by the old schema but
extreme, or tokens and control messages in other roles' names.
"""

import json
import os
import signal
import time
from contextlib import contextmanager

import msgpack
import numpy as np
import pytest

from conftest import alive, run_acting, wait_for

pytestmark = pytest.mark.slow


def results(out):
    return json.loads((out / "results.json").read_text())


@contextmanager
def adversary(out):
    """A plain Zenoh client on the run's first router, and the run's keys."""
    import zenoh

    from hfgat.keys import Keys
    from hfgat.zconf import client_config

    run = json.loads((out / "run.json").read_text())
    with zenoh.open(client_config(run["routers"][:1])) as s:
        yield s, Keys(run["run"])


def put_when_heard(s, key, payloads, timeout=20.0):
    """Publish on ``key`` once its subscribers are known (a fresh session drops what it
    puts before that)."""
    pub = s.declare_publisher(key)
    wait_for(lambda: pub.matching_status.matching, timeout, f"a subscriber of {key}")
    for p in payloads:
        pub.put(p)
    pub.undeclare()


def env(kind, src, body):
    return msgpack.packb({"v": 1, "k": kind, "src": src, "b": body}, use_bin_type=True)


def obs(uav, tick, sensed=(), radio=()):
    return env("obs", "world", {"tick": tick, "t": tick / 10, "uav": uav, "pos": [0.0, 0.0, 30.0],
                                "vel": [0.0, 0.0, 0.0], "goal": [100.0, 0.0, 30.0], "sensed": list(sensed),
                                "radio": [list(r) for r in radio]})


def act(uav, tick, report_sender=None, vcmd=(0.0, 0.0, -20.0)):
    return env("act", f"uav/{uav}", {"tick": tick, "uav": uav, "vcmd": list(vcmd), "compute_ms": 0.1,
                                     "malformed": 0, "report": None if report_sender is None else
                                     [report_sender, 0.0, 0.0, 0.0, 30.0, 0.0, 0.0, 0.0]})


def _attacks(s, k, out):
    """One crafted message (or token) per defect of issue 18, by item number."""
    from hfgat import wire

    theta_size = len(json.loads((out / "region0.0.json").read_text())["theta0"])

    def token(key, undeclare=True):
        t = s.liveliness().declare_token(f"{k.base}/alive/{key}")
        time.sleep(0.3)
        if undeclare:
            t.undeclare()
        return t

    grad = env("grad", "uav/0", {"uav": 0, "region": 0, "base_version": 0, "delta": b"\x00\x00\xc0\x7f", "samples": 1,
                                 "epsilon": 0.0, "discrepancies": [], "release_epsilon": 0.0, "seq": 1})
    return {
        1: lambda: put_when_heard(s, k.obs(1), [obs(1, 3, sensed=[1e300, 5.0, 0.0, 30.0, 0.0, 0.0, 0.0])]),
        2: lambda: (put_when_heard(s, k.act(2), [act(2, 3, report_sender=2 ** 63)]),
                    put_when_heard(s, k.obs(4), [obs(4, 3, radio=[[2 ** 63, 0.3, 0.0, 0.0, 30.0, 0.0, 0.0, 0.0]])])),
        5: lambda: token("uav/999"),
        6: lambda: put_when_heard(s, k.act(3), [act(3, 2 ** 62), act(3, 2 ** 40)]),
        7: lambda: put_when_heard(s, k.obs(5), [obs(5, 2 ** 62), obs(5, 2 ** 40)]),
        8: lambda: put_when_heard(s, k.model(0), [wire.encode(wire.ModelUpdate(
            "region0.0", 0, 10 ** 9, np.zeros(theta_size, np.float32), "region0.0"))]),
        9: lambda: token("region/0.-1", undeclare=False),
        10: lambda: put_when_heard(s, k.ctl_done, [wire.encode(wire.Done("world", "duration", ""))]),
        14: lambda: put_when_heard(s, k.grad(0, 0), [grad]),
    }


@pytest.fixture(scope="module")
def attacked(tmp_path_factory):
    """A 12-UAV lockstep run with federated learning, attacked with every message of
    ``_attacks`` (HFGAT_TEST_ATTACKS=1,6 makes only those, to see one defect alone)."""
    out = tmp_path_factory.mktemp("attacked") / "run"
    chosen = os.environ.get("HFGAT_TEST_ATTACKS")

    def attack(out):
        world = json.loads((out / "pids.json").read_text())["world"][0]
        # the mission waits while the attack is made (it would otherwise be over first)
        os.kill(world, signal.SIGSTOP)
        try:
            with adversary(out) as (s, k):
                for item, make in _attacks(s, k, out).items():
                    if chosen is None or str(item) in chosen.split(","):
                        make()
                time.sleep(0.5)
        finally:
            os.kill(world, signal.SIGCONT)

    p, _, _, stderr = run_acting(out, ("--scenario", "swap", "--uavs", "12", "--duration", "30", "--clock", "lockstep",
                                       "--seed", "5"), attack)
    return p.returncode, results(out), stderr


def test_no_uav_or_world_dies_of_an_extreme_value(attacked):
    code, res, stderr = attacked
    assert code == 0, stderr                       # item 5: the world crashed on alive/uav/999 (exit 1)
    assert res["process_deaths"] == []             # items 1, 2: UAVs 1 and all hearing 2**63 died
    assert all(u["process_alive_at_end"] for u in res["uavs"])


def test_a_forged_far_future_action_is_not_obeyed_and_the_uavs_own_ones_are(attacked):
    _, res, _ = attacked
    u3 = res["uavs"][3]
    others = [u["decisions"] for u in res["uavs"] if u["id"] != 3]
    assert not u3["collided"] and u3["decisions"] >= min(others) - 1      # item 6


def test_a_forged_far_future_observation_freezes_no_uav(attacked):
    _, res, _ = attacked
    assert res["missed_deadlines"] == 0                                     # item 7: every tick waited
    assert res["uavs"][5]["decisions"] >= min(u["decisions"] for u in res["uavs"]) - 1
    assert res["wall_s"] < 120


def test_a_forged_model_version_does_not_stall_learning(attacked):
    _, res, _ = attacked
    region = res["federated"]["regions"][0]
    unknown = sum(u["rejected_why"].get("unknown version", 0) for u in region["per_uav"])
    accepted = sum(u["accepted"] for u in region["per_uav"])
    assert accepted > 0 and unknown <= 2, region["per_uav"]                # item 8


def test_a_forged_server_token_leaves_the_region_its_leader(attacked):
    _, res, _ = attacked
    region = res["federated"]["regions"][0]
    assert region["model_version"] >= 2 and max(s["published"] for s in region["servers"]) >= 3   # item 9


def test_a_forged_done_does_not_end_the_mission(attacked):
    _, res, _ = attacked
    assert res["end_reason"] in ("duration", "all-done")
    assert res["sim_time_s"] > 5 and res["success_rate"] > 0.5              # item 10: ended at once, success 0


def test_every_drop_is_counted_where_it_happened(attacked):
    _, res, _ = attacked
    m = res["malformed_messages"]
    assert m["regional_servers"] >= 2              # item 14: the malformed update, at both servers
    assert m["world"] >= 4                         # the two forged actions of UAV 3, the false report, the 999 token
    assert m["agents"] >= 5                        # UAVs 1, 4 and 5 (two), and the model at each UAV of region 0
    assert m["launcher"] >= 2                      # the forged done, the unknown tokens
    assert m["total"] == sum(v for k, v in m.items() if k not in ("total", "basis") and v)


def test_missed_deadlines_are_counted_when_the_mission_ends_normally(tmp_path):
    """Item 12: a UAV stopped (SIGSTOP) for 3 s makes the lockstep world wait out its
    deadline (0.5 s here) on every tick meanwhile; the count was taken too late (0)."""
    (tmp_path / "short.toml").write_text('scenario = "swap"\n[world]\nlockstep_deadline_s = 0.5\n')

    def stop_a_uav(out):
        victim = json.loads((out / "pids.json").read_text())["uavs"]["2"]
        os.kill(victim, signal.SIGSTOP)   # at once: a lockstep mission of 6 UAVs may be over in a second
        time.sleep(3.0)
        os.kill(victim, signal.SIGCONT)

    out = tmp_path / "run"
    p, _, _, stderr = run_acting(out, ("--scenario", str(tmp_path / "short.toml"), "--uavs", "6", "--duration", "12",
                                       "--clock", "lockstep", "--no-fl"), stop_a_uav)
    assert p.returncode == 0, stderr
    res = results(out)
    assert res["end_reason"] in ("duration", "all-done")
    assert res["missed_deadlines"] >= 3, res["missed_deadlines"]


@pytest.mark.parametrize("role", ["world", "routers"])
def test_a_run_whose_world_or_router_died_still_writes_its_results(tmp_path, role):
    """Item 13: the run ends (exit 1, one line) and results.json says what it had and why."""
    def kill(out):
        time.sleep(2.0)
        pids = json.loads((out / "pids.json").read_text())
        os.kill(pids[role][0], signal.SIGKILL)
        return pids

    out = tmp_path / "run"
    p, pids, _, stderr = run_acting(out, ("--scenario", "swap", "--uavs", "6", "--duration", "60", "--clock", "realtime"),
                                    kill, timeout=90)
    victim = pids[role][0]
    assert p.returncode == 1
    assert "results.json" in stderr.strip().splitlines()[-1]
    res = results(out)
    assert res["end_reason"] == "failed" and res["failure"] and "killed by SIGKILL" in res["failure"]
    died = [d for d in res["process_deaths"] if d["pid"] == victim]
    assert died and died[0]["role"] == role.rstrip("s") and died[0]["exit"] == "killed by SIGKILL"
    assert res["n_uavs"] == 6 and len(res["uavs"]) == 6
    wait_for(lambda: not any(alive(pid) for pid in pids["uavs"].values()), 15, "the UAV processes to stop")


def test_a_dead_ledger_peer_is_in_the_results_and_outside_the_order_judgement(tmp_path):
    """Item 11: a peer killed with SIGKILL (it writes nothing) is among the deaths and the
    ledger's dead peers, and order agreement is judged among the live honest peers."""
    def kill_peer_3(out):
        time.sleep(4.0)
        victim = next(int(ln.split()[0]) for ln in os.popen(f"pgrep -af 'ledger.*{out}/ledger3.json'").read().splitlines())
        os.kill(victim, signal.SIGKILL)
        return victim

    out = tmp_path / "run"
    # crossing: nobody arrives within the 16 s, so the live peers gossip long enough after
    # the kill to order events wherever it lands (a swap can end all-done in 8 s)
    p, victim, _, stderr = run_acting(out, ("--scenario", "crossing", "--uavs", "8", "--duration", "16", "--clock",
                                            "realtime", "--ledger-peers", "4"), kill_peer_3)
    assert p.returncode == 0, stderr
    res = results(out)
    assert any(d["role"] == "ledger" and d["id"] == 3 and d["pid"] == victim for d in res["process_deaths"])
    led = res["ledger"]
    assert led["dead_peers"] == [3] and led["orders_judged_among"] == [0, 1, 2]
    assert led["orders_agree"] and min(led["ordered_lengths"].values()) > 0
