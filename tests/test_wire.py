import math

import msgpack
import numpy as np
import pytest

from hfgat import wire
from hfgat.errors import ConfigError, WireError
from hfgat.keys import Keys


def rand_vec(rng, n=3):
    return tuple(float(x) for x in rng.normal(0, 100, n))


def rand_report(rng):
    return wire.RadioReport(int(rng.integers(0, 500)), float(rng.uniform(0, 100)), rand_vec(rng), rand_vec(rng))


def rand_sensed(rng, k):
    """k detections: a whole-number track id, then position and velocity."""
    return tuple(v for _ in range(k) for v in (float(rng.integers(0, 500)), *rand_vec(rng, 6)))


def random_messages(seed):
    rng = np.random.default_rng(seed)
    k = int(rng.integers(0, 5))
    return [
        wire.Observation("world", int(rng.integers(0, 10**6)), float(rng.uniform(0, 1000)), int(rng.integers(0, 500)),
                         rand_vec(rng), rand_vec(rng), rand_vec(rng), rand_sensed(rng, k),
                         tuple(rand_report(rng) for _ in range(int(rng.integers(0, 4))))),
        wire.Action(f"uav/{seed}", int(rng.integers(0, 10**6)), int(rng.integers(0, 500)), rand_vec(rng),
                    float(rng.uniform(0, 10)), int(rng.integers(0, 9)), rand_report(rng) if seed % 2 else None,
                    float(rng.uniform(0, 2)), -1.0 if seed % 3 else 0.5, bool(seed % 2), rand_vec(rng, 2 * k)),
        wire.Start("launcher", tuple(int(x) for x in rng.integers(0, 500, 5))),
        wire.Progress("world", 3, 0.3, 25.0, 10, 2, 1),
        wire.Done("world", "duration", "/x/world_results.json"),
    ]


def test_federated_messages_round_trip_and_reject_bad_arrays():
    g = wire.GradUpdate("uav/1", 1, 0, 3, np.arange(5, dtype=np.float32), 10, 0.5, (2, 3), 0.64, 7)
    d = wire.decode(wire.encode(g))
    assert d.seq == 7
    np.testing.assert_array_equal(d.delta, g.delta)
    assert (d.uav, d.region, d.base_version, d.samples, d.discrepancies) == (1, 0, 3, 10, (2, 3))
    assert (d.epsilon, d.release_epsilon) == (0.5, 0.64)
    m = wire.decode(wire.encode(wire.ModelUpdate("r", -1, 4, np.ones(3, np.float32), "region0.0")))
    assert m.region == -1 and m.version == 4 and m.theta.tolist() == [1.0, 1.0, 1.0]
    t = wire.Threat("r", 0, 0.2, 0.1, 0.3, 0.2)
    assert wire.decode(wire.encode(t)) == t
    bad = msgpack.packb({"v": 1, "k": "grad", "src": "x", "b": {"uav": 1, "region": 0, "base_version": 0,
                                                                "delta": b"abc", "samples": 0, "epsilon": 0.0,
                                                                "discrepancies": []}})
    with pytest.raises(WireError, match="float32"):
        wire.decode(bad)
    nan = np.array([np.nan], dtype="<f4").tobytes()
    with pytest.raises(WireError, match="finite"):
        wire.decode(msgpack.packb({"v": 1, "k": "model", "src": "x", "b": {"region": 0, "version": 0, "theta": nan,
                                                                          "server": ""}}))
    with pytest.raises(WireError, match=r"\[0, 1\]"):
        wire.decode(wire.encode(wire.Threat("r", 0, 1.5, 0.1, 0.3, 0.2)))


@pytest.mark.parametrize("seed", range(20))
def test_round_trip(seed):
    for msg in random_messages(seed):
        assert wire.decode(wire.encode(msg)) == msg
        assert wire.decode(wire.encode(msg), type(msg)) == msg


def _env(kind="act", **body):
    base = {"tick": 1, "uav": 2, "vcmd": [0.0, 1.0, 2.0], "compute_ms": 0.5, "malformed": 0, "report": None}
    base.update(body)
    return msgpack.packb({"v": wire.SCHEMA_VERSION, "k": kind, "src": "uav/2", "b": base})


MALFORMED = [
    b"",
    b"\xff\xfe garbage",
    msgpack.packb([1, 2, 3]),
    msgpack.packb({"v": 99, "k": "act", "src": "x", "b": {}}),
    msgpack.packb({"v": 1, "k": "nosuch", "src": "x", "b": {}}),
    msgpack.packb({"v": 1, "k": "act", "src": 7, "b": {}}),
    _env(vcmd=[0.0, 1.0]),
    _env(vcmd=[0.0, float("nan"), 1.0]),
    _env(vcmd=[0.0, float("inf"), 1.0]),
    _env(vcmd="abc"),
    _env(tick=-1),
    _env(tick=True),
    _env(uav=1.5),
    _env(compute_ms="fast"),
    _env(report=[1, 2, 3]),
    _env(report=[1, 0.0, 1, 2, 3, 4, 5, "x"]),
    msgpack.packb({"v": 1, "k": "act", "src": "x", "b": {"tick": 1}}),
    msgpack.packb({"v": 1, "k": "obs", "src": "w", "b": {"tick": 1, "t": 0.0, "uav": 0, "pos": [0, 0, 0], "vel": [0, 0, 0],
                                                        "goal": [0, 0, 0], "sensed": [1.0] * 8, "radio": []}}),
    b"\x00" * (wire.MAX_MESSAGE_BYTES + 1),
]


@pytest.mark.parametrize("data", MALFORMED, ids=range(len(MALFORMED)))
def test_malformed_input_raises_wire_error(data):
    with pytest.raises(WireError):
        wire.decode(data)


def test_unexpected_kind_is_rejected():
    msg = wire.Start("launcher", (1, 2))
    with pytest.raises(WireError, match="expected a act"):
        wire.decode(wire.encode(msg), wire.Action)


def test_keys_are_scoped_by_run_and_parse_back():
    k = Keys("abc123")
    assert k.obs(7) == "hfgat/abc123/world/obs/7"
    assert k.parse_uav(k.act(42), "act") == 42
    assert k.parse_alive(k.alive("uav", 3)) == ("uav", "3")
    for bad in ("hfgat/other/world/act/1", "hfgat/abc123/world/act/x", "hfgat/abc123/world/act/-1"):
        with pytest.raises(WireError):
            k.parse_uav(bad, "act")
    with pytest.raises(ConfigError):
        Keys("bad/run")
    assert math.isfinite(wire.decode(_env()).compute_ms)


def test_ordered_decisions_parse_and_malformed_ones_raise():
    from hfgat.decisions import parse_decision, region_uav

    tx = b"coordinator region=1 uav=31 was=30"
    assert parse_decision(tx) == ("coordinator", {"region": "1", "uav": "31", "was": "30"})
    assert region_uav(tx, "coordinator") == (1, 31) and region_uav(tx, "quarantine") is None
    assert parse_decision(b"adopt model version=4 sha256=ab")[0] == "adopt model"
    with pytest.raises(WireError, match="integer"):
        region_uav(b"quarantine uav=x region=0", "quarantine")


def test_a_decision_goes_to_submit_copies_distinct_peers():
    from hfgat.decisions import SUBMIT_COPIES, submit_peers

    assert SUBMIT_COPIES == 2
    assert submit_peers(3, 5) == [3, 4] and submit_peers(4, 5) == [4, 0]
    assert submit_peers(7, 5, 1) == [2]
    assert submit_peers(0, 1) == [0]            # one peer: one copy, not the same one twice
    assert all(len(set(submit_peers(f, n))) == min(2, n) for n in range(1, 11) for f in range(12))


# ---------------------------------------------------------------- bounds and membership (issue 18)
def _obs(**over):
    body = {"tick": 5, "t": 0.5, "uav": 1, "pos": [0.0, 0.0, 10.0], "vel": [1.0, 0.0, 0.0], "goal": [50.0, 0.0, 10.0],
            "sensed": [2.0, 5.0, 0.0, 10.0, 0.0, 0.0, 0.0], "radio": [[3, 0.4, 9.0, 1.0, 10.0, 0.0, 0.0, 0.0]]}
    body.update(over)
    return msgpack.packb({"v": 1, "k": "obs", "src": "world", "b": body})


def _act(**over):
    body = {"tick": 5, "uav": 3, "vcmd": [1.0, 0.0, 0.0], "compute_ms": 1.0, "malformed": 0,
            "report": [3, 0.5, 1.0, 2.0, 10.0, 0.0, 0.0, 0.0], "risks": [2.0, 0.3], "rrisks": []}
    body.update(over)
    return msgpack.packb({"v": 1, "k": "act", "src": "uav/3", "b": body})


@pytest.mark.parametrize("over", [
    {"sensed": [1e300, 5.0, 0.0, 10.0, 0.0, 0.0, 0.0]},       # item 1: a track id that overflowed an int
    {"sensed": [2.5, 5.0, 0.0, 10.0, 0.0, 0.0, 0.0]},         # not a whole number
    {"sensed": [-1.0, 5.0, 0.0, 10.0, 0.0, 0.0, 0.0]},
    {"radio": [[2 ** 63, 0.4, 9.0, 1.0, 10.0, 0.0, 0.0, 0.0]]},  # item 2: a sender beyond any id
    {"tick": 2 ** 62}, {"tick": 2 ** 64 - 1}, {"uav": 2 ** 63}, {"tick": -1}, {"tick": 5.0}, {"tick": True},
    {"pos": [1e300, 0.0, 0.0]}, {"t": 1e12}, {"goal": [2 ** 64 - 1, 0, 0]}, {"vel": [float("nan"), 0, 0]},
    {"sensed": [2.0, 5.0, 0.0, 10.0, 0.0, 0.0, 0.0] * (wire.MAX_ROWS + 1)},
])
def test_observations_with_extreme_values_are_malformed(over):
    wire.decode(_obs())                       # the base message is valid
    with pytest.raises(WireError):
        wire.decode(_obs(**over), wire.Observation)


def test_an_observation_names_only_the_runs_uavs():
    o = wire.decode(_obs())
    o.check_member(1, 4)
    for uav, n in ((2, 4), (1, 3), (1, 2)):   # another UAV's key; the run has no UAV 3 (radio) or 2 (sensed)
        with pytest.raises(WireError):
            o.check_member(uav, n)


@pytest.mark.parametrize("over", [
    {"report": [2, 0.5, 1.0, 2.0, 10.0, 0.0, 0.0, 0.0]},      # a broadcast in another UAV's name
    {"report": [2 ** 63, 0.5, 1.0, 2.0, 10.0, 0.0, 0.0, 0.0]},
    {"risks": [99.0, 0.3]}, {"risks": [2.0, 1.5]}, {"rrisks": [2.0, -0.1]}, {"uav": 7},
])
def test_an_action_is_its_uavs_own_and_rates_the_runs_uavs(over):
    wire.decode(_act()).check_member(3, 10)
    with pytest.raises(WireError):
        wire.decode(_act(**over)).check_member(3, 10)


def test_model_weights_are_bounded():
    m = wire.ModelUpdate("r", 0, 1, np.array([1.0, float(wire.MAX_WEIGHT) * 2], np.float32), "s")
    with pytest.raises(WireError, match="magnitude"):
        wire.decode(wire.encode(m))


def test_control_messages_verify_only_under_the_runs_control_key():
    from hfgat.control import ControlKey

    key = ControlKey.generate("hfgat/run1")
    public = ControlKey("hfgat/run1", key.public_hex)
    done = wire.Done("world", "duration", "/x")
    assert wire.decode(wire.encode(done, key), wire.Done, verify=public) == done
    with pytest.raises(WireError, match="unsigned"):
        wire.decode(wire.encode(done), wire.Done, verify=public)            # item 10: a plain forged done
    with pytest.raises(WireError, match="signature"):
        wire.decode(wire.encode(done, ControlKey.generate("hfgat/run1")), wire.Done, verify=public)
    with pytest.raises(WireError, match="signature"):                      # signed for another run
        wire.decode(wire.encode(done, ControlKey("hfgat/run2", key.public_hex, key.private_hex)), wire.Done,
                    verify=public)
    env = msgpack.unpackb(wire.encode(done, key))
    env["sb"] = msgpack.packb({"reason": "collision", "results_path": "/x"})  # the body changed, the signature kept
    with pytest.raises(WireError, match="signature"):
        wire.decode(msgpack.packb(env), wire.Done, verify=public)
    with pytest.raises(ValueError):
        public.sign("done", "world", b"")                                   # the public half cannot sign


def test_a_uav_answers_no_tick_further_ahead_than_the_world_could_be():
    from agents.agent import TickFilter

    f = TickFilter(10.0, now=0.0)
    assert f.verdict(0, 0.1) == "new"
    assert f.verdict(2 ** 62, 0.2) == "refused"          # item 7: a forged far-future tick
    assert f.verdict(1, 0.2) == "new" and f.verdict(1, 0.3) == "repeat"
    assert f.verdict(40, 0.4) == "refused"               # 0.2 s later the world can be a few ticks on, not 39
    assert f.verdict(30, 3.0) == "new"                   # after 2.7 s (realtime) it can
    assert f.verdict(29, 3.1) == "stale"                 # an older one is skipped ...


def test_a_uav_follows_the_world_again_when_it_re_sends_a_tick_older_than_a_forged_one():
    from agents.agent import TickFilter

    f = TickFilter(10.0, now=0.0)
    assert f.verdict(0, 0.0) == "new"
    assert f.verdict(2, 0.0) == "new"                    # forged, but plausible
    assert f.verdict(1, 0.1) == "stale"                  # the world's tick 1 ...
    assert f.verdict(1, 3.4) == "new"                    # ... re-sent: the world waits for it, follow it
    assert f.verdict(2, 3.5) == "new"


def test_orders_agree_only_among_live_honest_peers_that_all_ordered():
    from hfgat.results import ORDER_LAG_EVENTS, order_agreement

    full = [f"e{i}" for i in range(200)]
    ok = order_agreement({0: full, 1: full[:-5], 2: full})
    assert ok["orders_agree"] and ok["orders_judged_among"] == [0, 1, 2] and ok["lagging_peers"] == []
    empty = order_agreement({0: full, 1: [], 2: full})             # item 25: a peer that ordered nothing
    assert not empty["orders_agree"] and empty["orders_consistent"] and empty["lagging_peers"] == [1]
    assert not order_agreement({0: full, 1: full[:-(ORDER_LAG_EVENTS + 1)]})["orders_agree"]
    assert not order_agreement({0: full, 1: full[:10] + ["x"]})["orders_agree"]   # a conflicting order
    assert order_agreement({})["orders_agree"] is None             # no live honest peer: no order to agree on
    assert order_agreement({0: [], 1: []})["orders_agree"] is None


def test_a_world_that_ends_by_itself_after_its_done_is_no_death(tmp_path):
    """The world exits 0 once it has sent ctl/done; the launcher's last look at its
    children came after that (a race) and took it for a dead world, failing the run."""
    from types import SimpleNamespace

    from hfgat import wire
    from hfgat.launcher import Child, Launcher, RunOptions

    la = Launcher(RunOptions(uavs=2, duration=5.0, stack="geometric", out=str(tmp_path / "run"), quiet=True))
    la.children = [Child("world", 0, SimpleNamespace(pid=1, exitcode=0))]
    la.done = wire.Done("world", "duration", "")
    la._check_children()
    assert la.deaths == [] and la.failure is None
    la.children = [Child("world", 0, SimpleNamespace(pid=1, exitcode=0))]
    la.done = None                                 # before its done it is a death, and ends the run
    la._check_children()
    assert la.deaths[0]["role"] == "world" and "exit code 0" in la.failure


def test_a_report_carries_its_senders_results_and_refuses_bombs_and_non_maps():
    import zlib

    from hfgat.control import ControlKey

    key = ControlKey.generate("hfgat/r")
    doc = {"server": "region0.0", "accepted": {"3": 4}, "order": ["ab" * 32] * 500}
    rep = wire.decode(wire.encode(wire.Report.of("region-0-0", doc), key), wire.Report, verify=key)
    assert rep.src == "region-0-0" and rep.doc() == doc
    for packed in (zlib.compress(b"[1, 2]"), zlib.compress(b"{not json"), b"not deflated",
                   zlib.compress(b" " * (wire.MAX_REPORT_BYTES + 1)), zlib.compress(b"{}")[:-3]):
        with pytest.raises(WireError):
            wire.decode(wire.encode(wire.Report("uav-1", packed)), wire.Report).doc()
    with pytest.raises(WireError):
        wire.Report.from_body("uav-1", {"packed": "text"})
    with pytest.raises(WireError):                      # signed, but by another key
        wire.decode(wire.encode(wire.Report.of("uav-1", {}), ControlKey.generate("hfgat/r")), verify=key)


def test_report_keys_name_one_enrolled_member():
    k = Keys("r")
    assert k.report("uav-3") == "hfgat/r/report/uav-3" and k.parse_report(k.report("region-0-1")) == "region-0-1"
    for bad in ("uav/3", "*", "uav-3/x", "", "UAV-3", "uav-3-4-5"):
        with pytest.raises(ValueError):
            k.report(bad)
    assert k.parse_report("hfgat/r/report/uav-3/x") is None and k.parse_report("hfgat/other/report/uav-3") is None


def test_only_a_receiver_expecting_a_report_takes_one_above_the_message_limit():
    import os

    big = wire.encode(wire.Report("ledger-0", os.urandom(wire.MAX_MESSAGE_BYTES + 10)))
    assert len(wire.decode(big, wire.Report).packed) == wire.MAX_MESSAGE_BYTES + 10
    with pytest.raises(WireError):
        wire.decode(big)
    with pytest.raises(WireError):
        wire.decode(wire.encode(wire.Report("ledger-0", os.urandom(wire.MAX_REPORT_BYTES + 10))), wire.Report)


def test_an_action_says_whether_the_shield_replaced_its_command():
    a = wire.Action("uav/1", 3, 1, (1.0, 0.0, 0.0), 0.5, shielded=True)
    assert wire.decode(wire.encode(a), wire.Action).shielded is True
    body = msgpack.unpackb(wire.encode(a))
    body["b"]["shielded"] = 1
    with pytest.raises(WireError):
        wire.decode(msgpack.packb(body), wire.Action)
