"""Fuzzing a live run on every key (issue 18): schema-valid but extreme values, wrong
types and random bytes, from a plain Zenoh client on the run's router.

Every message the fuzzer sends is one its receivers must refuse (each candidate is
checked in process against the receiver's own validation, and kept only if refused),
so the run must go on exactly as a clean run on the same seed: no process dies, each
receiver counts what it dropped, and, in lockstep without federated learning, every
UAV flies the same trajectory to the bit. With federated learning (asynchronous, so
not bitwise reproducible) the outcome must match: the same collisions and successes.
"""

import json
import os
import random
import signal
import time

import msgpack
import numpy as np
import pytest

from conftest import run_acting
from test_adversary import adversary, put_when_heard, results
from test_ledger_fuzz import EXTREMES, _mutations, _peer_messages, _random_bytes

pytestmark = pytest.mark.slow

UAVS = 8
ARGS = ("--scenario", "swap", "--uavs", str(UAVS), "--duration", "20", "--clock", "lockstep", "--seed", "11")
FAR_TICK = 2 ** 30
"""a tick no mission of these tests reaches (nor could reach while the fuzz is sent)"""
BAD_TOKENS = ["uav/999", "uav/x", "uav/-1", "uav/1.5", "uav/12345678901", "region/0.-1", "region/0.7", "region/x",
              "region/1", "ledger/99", "world/1", "router/zz", "nosuchrole/1"]


def _envelopes(rng, kind, src, body, k):
    """Candidates for one message kind: its body with one field extreme, the envelope
    with one field extreme, wrong top-level types, random bytes."""
    env = {"v": 1, "k": kind, "src": src, "b": body}
    out = [{**env, "b": b} for b in _mutations(body, rng, k)] + _mutations(env, rng, k // 2)
    out += [rng.choice(EXTREMES) for _ in range(k // 4)]
    return [msgpack.packb(m) for m in out] + _random_bytes(rng, k // 4)


def _refused(raw, check) -> bool:
    from hfgat.errors import WireError

    try:
        return check(raw) is False
    except WireError:
        return True


def swarm_fuzz(rng, k, theta_size, keys):
    """(key, payloads) pairs for the swarm's keys, each payload refused by its receivers."""
    from hfgat import wire

    def obs_ok(uav):
        def check(raw):
            o = wire.decode(raw, wire.Observation)
            o.check_member(uav, UAVS)
            return o.tick < FAR_TICK    # the UAV would answer a tick near its own: such a forgery is no fuzz
        return check

    def act_ok(uav):
        def check(raw):
            a = wire.decode(raw, wire.Action)
            a.check_member(uav, UAVS)
            return a.tick < FAR_TICK    # the world obeys an action for a tick it sent
        return check

    def model_ok(region):
        def check(raw):
            m = wire.decode(raw, wire.ModelUpdate)
            return m.region == region and m.theta.size == theta_size and m.version <= wire.MAX_VERSION_AHEAD
        return check

    def threat_ok(raw):
        return wire.decode(raw, wire.Threat).region == 0

    def grad_ok(uav):
        def check(raw):
            g = wire.decode(raw, wire.GradUpdate)
            return g.uav == uav and g.region == 0
        return check

    obs = {"tick": FAR_TICK, "t": 1.0, "uav": 1, "pos": [0.0, 0.0, 30.0], "vel": [0.0, 0.0, 0.0],
           "goal": [50.0, 0.0, 30.0], "sensed": [2.0, 5.0, 0.0, 30.0, 0.0, 0.0, 0.0],
           "radio": [[3, 0.9, 1.0, 0.0, 30.0, 0.0, 0.0, 0.0]]}
    act = {"tick": FAR_TICK, "uav": 2, "vcmd": [0.0, 0.0, -5.0], "compute_ms": 1.0, "malformed": 0,
           "report": [2, 1.0, 0.0, 0.0, 30.0, 0.0, 0.0, 0.0], "risks": [1.0, 0.5]}
    model = {"region": 0, "version": 10 ** 9, "theta": np.zeros(theta_size, "<f4").tobytes(), "server": "region0.0"}
    threat = {"region": 0, "theta": 0.5, "r_reject": 0.1, "d_anomaly": 0.1, "c_comm": 0.1}
    grad = {"uav": 0, "region": 0, "base_version": 0, "delta": np.zeros(theta_size, "<f4").tobytes(), "samples": 1,
            "epsilon": 0.1, "discrepancies": [], "release_epsilon": 0.1, "seq": 1}
    start = wire.encode(wire.Start("launcher", tuple(range(UAVS))))        # valid but unsigned
    done = wire.encode(wire.Done("world", "duration", ""))
    progress = wire.encode(wire.Progress("world", 1, 0.1, 20.0, UAVS, UAVS, 0))
    keep = lambda cands, check: [c for c in cands if _refused(c, check)]                 # noqa: E731
    plan = [(keys.obs(1), keep(_envelopes(rng, "obs", "world", obs, k), obs_ok(1))),
            (keys.obs(6), keep(_envelopes(rng, "obs", "world", {**obs, "uav": 6}, k), obs_ok(6))),
            (keys.act(2), keep(_envelopes(rng, "act", "uav/2", act, k), act_ok(2))),
            (keys.act(5), keep(_envelopes(rng, "act", "uav/5", {**act, "uav": 5}, k), act_ok(5))),
            (keys.ctl_start, [start] + _envelopes(rng, "start", "launcher", {"uavs": [0]}, k // 4)),
            (keys.ctl_progress, [progress] + _envelopes(rng, "progress", "world", wire.Progress(
                "world", 1, 0.1, 20.0, 1, 1, 0).body(), k // 4)),
            (keys.ctl_done, [done] + _envelopes(rng, "done", "world", {"reason": "x", "results_path": ""}, k // 4)),
            (keys.model(0), keep(_envelopes(rng, "model", "region0.0", model, k), model_ok(0))),
            (keys.model(-1), keep(_envelopes(rng, "model", "region0.0", {**model, "region": -1}, k), model_ok(-1))),
            (keys.threat(0), keep(_envelopes(rng, "threat", "region0.0", threat, k), threat_ok)),
            (keys.grad(0, 0), keep(_envelopes(rng, "grad", "uav/0", grad, k), grad_ok(0)))]
    return plan


def ledger_fuzz(rng, k, keys, peers):
    msgs = _peer_messages(rng, k)
    plan = [(keys.ledger_events, msgs["events"])]
    for i in range(peers):
        plan += [(keys.ledger_sync(i), msgs["sync"][i::peers]), (keys.ledger_sth(i), msgs["sth"][i::peers]),
                 (keys.ledger_store(i), msgs["store"][i::peers]), (keys.ledger_submit(i), _random_bytes(rng, 20)),
                 (keys.ledger_ordered(i), _random_bytes(rng, 10) + [msgpack.packb(rng.choice(EXTREMES))
                                                                     for _ in range(10)])]
    return plan


def fuzzed_run(out, *extra, ledger_peers=0, seed=7, k=60):
    """The run of ARGS + extra, fuzzed while its world is paused (the mission waits, so
    every message arrives while it runs). The plan it sent, and the run's exit code."""
    rng = random.Random(seed)

    def fuzz(out):
        world = json.loads((out / "pids.json").read_text())["world"][0]
        os.kill(world, signal.SIGSTOP)
        try:
            with adversary(out) as (s, keys):
                region = out / "region0.0.json"
                theta_size = len(json.loads(region.read_text())["theta0"]) if region.exists() else 6
                plan = swarm_fuzz(rng, k, theta_size, keys)
                if ledger_peers:
                    plan += ledger_fuzz(rng, k, keys, ledger_peers)
                for key, payloads in plan:
                    if "/fl/" in key and not region.exists():
                        continue            # no federated learning: nobody listens there
                    put_when_heard(s, key, payloads)
                tokens = [s.liveliness().declare_token(f"{keys.base}/alive/{t}") for t in BAD_TOKENS]
                time.sleep(0.5)
                for t in tokens:
                    t.undeclare()
                time.sleep(0.5)
        finally:
            os.kill(world, signal.SIGCONT)
        return plan

    p, plan, _, stderr = run_acting(out, (*ARGS, *extra), fuzz)
    assert p.returncode == 0, stderr
    return {key: len(v) for key, v in plan}


def clean_run(out, *extra):
    p, _, _, stderr = run_acting(out, (*ARGS, *extra), lambda out: None)
    assert p.returncode == 0, stderr
    return results(out)


def _sent(plan, *parts):
    return sum(n for key, n in plan.items() if any(key.endswith(p) for p in parts))


def test_a_fuzzed_run_without_learning_flies_exactly_as_a_clean_one(tmp_path):
    clean = clean_run(tmp_path / "clean", "--no-fl", "--ledger-peers", "4")
    plan = fuzzed_run(tmp_path / "fuzzed", "--no-fl", "--ledger-peers", "4", ledger_peers=4)
    res = results(tmp_path / "fuzzed")
    assert res["process_deaths"] == [] and res["processes_killed_at_stop"] == []
    assert set(res["callback_errors"].values()) == {0}          # every drop was by a check, none by a crash
    a = np.load(tmp_path / "clean" / "trajectory.npz")["positions"]
    b = np.load(tmp_path / "fuzzed" / "trajectory.npz")["positions"]
    assert a.shape == b.shape and np.array_equal(a, b)
    assert (res["collision_rate"], res["success_rate"]) == (clean["collision_rate"], clean["success_rate"])
    m = res["malformed_messages"]
    # each receiver counted at least what was sent to it; the UAVs' and the world's exactly
    # (the ordered stream's copies each count once at every process that reads it)
    ordered = _sent(plan, *[f"/ordered/{i}" for i in range(4)])
    uav_tokens = sum(t.startswith("uav/") for t in BAD_TOKENS)
    assert m["world"] == _sent(plan, "/act/2", "/act/5", "/ctl/start") + 2 * uav_tokens + ordered
    assert m["agents"] == _sent(plan, "/obs/1", "/obs/6") + UAVS * ordered
    assert m["launcher"] == _sent(plan, "/ctl/progress", "/ctl/done") + 2 * len(BAD_TOKENS)
    sent_to_peers = sum(n for key, n in plan.items() if "/ledger/" in key and "/ordered/" not in key)
    assert m["ledger_peers"] >= sent_to_peers
    assert res["ledger"]["orders_consistent"] and res["ledger"]["dead_peers"] == []


def test_a_fuzzed_run_with_federated_learning_ends_as_a_clean_one(tmp_path):
    clean = clean_run(tmp_path / "clean")
    plan = fuzzed_run(tmp_path / "fuzzed")
    res = results(tmp_path / "fuzzed")
    assert res["process_deaths"] == [] and set(res["callback_errors"].values()) == {0}
    assert (res["collision_rate"], res["success_rate"]) == (clean["collision_rate"], clean["success_rate"])
    m = res["malformed_messages"]
    fl = _sent(plan, "/fl/0/model", "/fl/0/threat")
    assert m["agents"] == _sent(plan, "/obs/1", "/obs/6") + UAVS * fl
    # both servers: the updates, threats and global models they refused, the done, the bad server tokens
    region_tokens = sum(t.startswith("region/") for t in BAD_TOKENS)
    assert m["regional_servers"] >= 2 * (_sent(plan, "/grad/0", "/fl/0/threat", "/fl/-1/model") + region_tokens)
    fed = res["federated"]["regions"][0]
    assert fed["model_version"] >= 1 and sum(u["accepted"] for u in fed["per_uav"]) > 0
