"""Enrolled identities, mutual TLS and the routers' access control (issue 20).

Every forgery that an outsider could do on the open bus (README, "Bad input and hostile
messages"), tried again with the deployment's identities on: a real router process with
the access control ``hfgat.acl`` generates, real TLS sessions with the certificates
``hfgat enroll`` issues. A member that sends in another member's name is refused at the
router, and nothing reaches the victim; a process without the deployment's certificate
cannot connect at all. Each refusal is checked beside the same member's own message on
the same key family, which does arrive (so a refusal is not a broken link).
"""

import json
import subprocess
import sys
import time

import pytest

from conftest import ROOT, wait_for

RUN = "sectest"


@pytest.fixture(scope="module")
def deployment(tmp_path_factory):
    from hfgat.enroll import enroll

    d = tmp_path_factory.mktemp("enrolled") / "dep"
    dep = enroll(str(d), RUN, uavs=8, regions=1, ledger_peers=4, routers=1)
    return d, dep


@pytest.fixture(scope="module")
def router(deployment):
    from hfgat.proc import child_env, stop_processes
    from hfgat.zconf import free_port, wait_port

    d, _ = deployment
    port = free_port()
    ep = f"tls/127.0.0.1:{port}"
    p = subprocess.Popen([sys.executable, "-m", "hfgat.router", "--listen", ep, "--identity", str(d / "router-0")],
                         cwd=ROOT, env=child_env(), start_new_session=True)
    try:
        wait_port("127.0.0.1", port, 20)
        yield ep
    finally:
        stop_processes([p])


def session(deployment, router, cn):
    import zenoh

    from hfgat.pki import load_identity
    from hfgat.zconf import client_config

    return zenoh.open(client_config([router], load_identity(deployment[0] / cn)))


class Inbox:
    """What one member's session receives on a key."""

    def __init__(self, s, key):
        self.got = []
        self.sub = s.declare_subscriber(key, lambda x: self.got.append((str(x.key_expr), x.payload.to_bytes())))


def _publish(s, key, payload):
    """A declared publisher, as the processes use, and a plain put."""
    pub = s.declare_publisher(key)
    time.sleep(0.3)              # the router's declarations of who subscribes reach the publisher
    pub.put(payload)
    s.put(key, payload)
    pub.undeclare()


FORGERIES = [
    # (forger, key it has no right to, victim, key the victim listens on, the member whose key it is)
    pytest.param("uav-3", "world/act/4", "world", "world/act/*", "uav-4", id="action-as-another-uav"),
    pytest.param("uav-3", "world/obs/5", "uav-5", "world/obs/5", "world", id="observation-as-the-world"),
    pytest.param("uav-3", "fl/0/grad/2", "region-0-0", "fl/0/grad/*", "uav-2", id="model-update-as-another-uav"),
    pytest.param("uav-3", "fl/0/model", "uav-5", "fl/0/model", "region-0-0", id="model-as-the-server"),
    pytest.param("uav-3", "ctl/done", "operator", "ctl/done", "world", id="done-as-the-world"),
    pytest.param("uav-3", "ctl/stop", "world", "ctl/stop", "operator", id="stop-as-the-operator"),
    pytest.param("world", "world/act/2", "region-0-1", "world/act/*", "uav-2", id="world-as-a-uav"),
    pytest.param("region-0-0", "world/obs/1", "uav-1", "world/obs/1", "world", id="server-as-the-world"),
    pytest.param("ledger-1", "ledger/ordered/2", "uav-6", "ledger/ordered/*", "ledger-2", id="peer-as-another-peer"),
    pytest.param("uav-3", "report/region-0-0", "world", "report/*", "region-0-0", id="report-as-the-server"),
]


@pytest.mark.parametrize("forger,key,victim,listens,owner", FORGERIES)
def test_a_member_sending_in_another_members_name_is_refused_at_the_router(deployment, router, forger, key, victim,
                                                                          listens, owner):
    base = f"hfgat/{RUN}/"
    with session(deployment, router, victim) as v, session(deployment, router, forger) as f, \
            session(deployment, router, owner) as o:
        inbox = Inbox(v, base + listens)
        time.sleep(0.3)
        _publish(f, base + key, b"forged")
        _publish(o, base + key, b"genuine")
        wait_for(lambda: inbox.got, 10, f"{owner}'s own message on {key}")
        time.sleep(0.3)
        assert [p for _, p in inbox.got] == [b"genuine", b"genuine"]


def test_a_uav_may_send_on_its_own_keys(deployment, router):
    base = f"hfgat/{RUN}/"
    with session(deployment, router, "uav-3") as u, session(deployment, router, "world") as w, \
            session(deployment, router, "region-0-0") as r, session(deployment, router, "ledger-0") as p:
        acts, grads, store = Inbox(w, base + "world/act/*"), Inbox(r, base + "fl/*/grad/*"), Inbox(p, base + "ledger/store/0")
        time.sleep(0.3)
        for key in ("world/act/3", "fl/0/grad/3", "ledger/store/0"):
            _publish(u, base + key, b"mine")
        wait_for(lambda: acts.got and grads.got and store.got, 10, "uav-3's own messages")


def test_the_world_takes_each_members_report_only_signed_in_its_own_name(deployment, router):
    """The world's collector (``hfgat.collect``) on the secure router: uav-3's own report
    is taken; on its own key, a report signed with another member's key, one that names
    another sender, garbage and a deflate bomb are dropped and counted; a repeat does not
    replace the first; a member seen live that never reports is waited for only while its
    token lives."""
    import zlib

    from hfgat import wire
    from hfgat.collect import Collector
    from hfgat.keys import Keys
    from hfgat.pki import load_identity

    d, dep = deployment
    keys = Keys(RUN)
    own, other = load_identity(d / "uav-3").control_key(), load_identity(d / "uav-4").control_key()
    with session(deployment, router, "world") as w, session(deployment, router, "uav-3") as u, \
            session(deployment, router, "uav-5") as quiet:
        col = Collector(w, keys, dep)
        token = u.liveliness().declare_token(keys.alive("uav", 3))
        silent = quiet.liveliness().declare_token(keys.alive("uav", 5))
        wait_for(lambda: col.seen == {"uav-3", "uav-5"}, 10, "the two UAVs' tokens")
        bomb = zlib.compress(b" " * (wire.MAX_REPORT_BYTES + 10))
        for msg in (wire.encode(wire.Report.of("uav-3", {"uav": 3, "x": "signed by uav-4"}), other),
                    wire.encode(wire.Report.of("uav-4", {"uav": 4}), own), b"\x00garbage",
                    wire.encode(wire.Report("uav-3", bomb), own),
                    wire.encode(wire.Report.of("uav-3", {"uav": 3, "process": {"pid": 7}}), own),
                    wire.encode(wire.Report.of("uav-3", {"uav": 3, "x": "a repeat"}), own)):
            _publish(u, keys.report("uav-3"), msg)
        wait_for(lambda: col.repeats >= 3, 10, "every report to arrive")
        assert col.docs == {"uav-3": {"uav": 3, "process": {"pid": 7}}}
        assert col.malformed == 2 * 4 and col.errors.total == 0       # each put twice by _publish
        t0 = time.monotonic()
        col.wait(1.0)                                                  # uav-5 is live and has not reported
        assert time.monotonic() - t0 >= 0.9
        silent.undeclare()
        wait_for(lambda: "uav-5" not in col.live, 10, "uav-5's token to end")
        t0 = time.monotonic()
        col.wait(30.0)
        assert time.monotonic() - t0 < 5.0
        token.undeclare()
        col.close()


def test_a_liveliness_token_in_another_members_name_is_refused(deployment, router):
    base = f"hfgat/{RUN}/alive/"
    with session(deployment, router, "world") as w, session(deployment, router, "uav-3") as u:
        seen = []
        ls = w.liveliness().declare_subscriber(base + "**", lambda x: seen.append(str(x.key_expr)), history=True)
        own = u.liveliness().declare_token(base + "uav/3")
        ghost = u.liveliness().declare_token(base + "uav/4")
        server = u.liveliness().declare_token(base + "region/0.0")
        wait_for(lambda: base + "uav/3" in seen, 10, "uav-3's own token")
        time.sleep(0.5)
        assert base + "uav/4" not in seen and base + "region/0.0" not in seen
        for t in (own, ghost, server, ls):
            t.undeclare()


def test_only_the_deployments_certificates_connect(deployment, router, tmp_path):
    """No plain TCP on a secure router, no TLS without a client certificate, and no
    certificate of another CA, even one with a member's common name."""
    import zenoh

    from hfgat.enroll import enroll
    from hfgat.pki import load_identity
    from hfgat.zconf import client_config

    other = enroll(str(tmp_path / "other"), RUN, uavs=8)
    impostor = load_identity(tmp_path / "other" / "uav-3")
    assert other.members["uav-3"] != deployment[1].members["uav-3"]
    plain = client_config([router.replace("tls/", "tcp/")])
    no_cert = client_config([router])
    no_cert.insert_json5("transport/link/tls", json.dumps({"root_ca_certificate": str(deployment[0] / "ca" / "ca.pem")}))
    for name, conf in (("plain tcp", plain), ("tls without a certificate", no_cert),
                       ("another CA's uav-3", client_config([router], impostor))):
        conf.insert_json5("connect/timeout_ms", "1500")
        with pytest.raises(zenoh.ZError):
            zenoh.open(conf).close()
            pytest.fail(f"{name} connected")


def test_enrolled_keys_are_not_the_seed_keys(deployment):
    """Whoever knows a run's seed cannot sign as an enrolled UAV."""
    from hfgat.identity import public_bytes, uav_key

    d, dep = deployment
    seeds = {public_bytes(uav_key(s, u)).hex() for s in range(3) for u in range(8)}
    assert not seeds & set(dep.uav_keys())
    assert len(set(dep.members.values())) == len(dep.members)


def test_an_identity_is_checked_before_use(deployment, tmp_path):
    import shutil

    from hfgat.errors import ConfigError
    from hfgat.pki import load_identity

    d, _ = deployment
    assert load_identity(d / "uav-3", cn="uav-3", run=RUN).cn == "uav-3"
    for kwargs, why in (({"cn": "uav-4"}, "not 'uav-4'"), ({"role": "world"}, "not a world"), ({"run": "x"}, "run 'sectest'")):
        with pytest.raises(ConfigError, match=why):
            load_identity(d / "uav-3", **kwargs)
    swapped = tmp_path / "swapped"
    shutil.copytree(d / "uav-3", swapped)
    shutil.copy(d / "uav-4" / "key.pem", swapped / "key.pem")
    with pytest.raises(ConfigError, match="not the key of"):
        load_identity(swapped)
    with pytest.raises(ConfigError, match="not a directory"):
        load_identity(tmp_path / "missing")


@pytest.mark.slow
def test_a_secure_run_flies_with_the_ledger_and_refuses_outsiders(tmp_path):
    """``hfgat run --secure``: the mission, federated learning and the ledger work over
    mutual TLS with access control; critical events are signed by the enrolled UAV keys
    and accepted by the peers; an outsider cannot connect to the run's router."""
    import zenoh

    from hfgat.zconf import client_config

    out = tmp_path / "run"
    outsider = []

    def act(out_dir):
        run = json.loads((out_dir / "run.json").read_text())
        assert all(e.startswith("tls/") for e in run["routers"])
        conf = client_config([run["routers"][0].replace("tls/", "tcp/")])
        conf.insert_json5("connect/timeout_ms", "1500")
        try:
            zenoh.open(conf).close()
            outsider.append("connected")
        except zenoh.ZError:
            outsider.append("refused")

    from conftest import run_acting

    # flying 10 m under a 60 m ceiling, every UAV has a critical event (a geofence approach) every 2 s
    scenario = tmp_path / "low-ceiling.toml"
    scenario.write_text('scenario = "swap"\n[params]\naltitude = 50.0\n[world]\naltitude_cap_m = 60.0\n')
    p, _, _, err = run_acting(out, ["--secure", "--scenario", str(scenario), "--uavs", "6", "--duration", "20",
                                    "--ledger-peers", "4"], act, timeout=300)
    assert p.returncode == 0, err[-2000:]
    res = json.loads((out / "results.json").read_text())
    assert outsider == ["refused"]
    assert res["collision_rate"] == 0.0 and res["process_deaths"] == []
    assert res["end_reason"] in ("duration", "all-done") and res["observations_answered"] == res["observations_published"]
    assert all(v == 0 for k, v in res["malformed_messages"].items() if isinstance(v, int)), res["malformed_messages"]
    ce = res["ledger"]["critical_events"]
    assert ce["proofs_received"] >= 6 and ce["proofs_rejected"] == 0
    dep = json.loads((out / "identity" / "deployment.json").read_text())
    assert json.loads((out / "ledger" / "uavs.json").read_text()) == [dep["members"][f"uav-{i}"] for i in range(6)]


@pytest.mark.parametrize("args,says", [
    (["enroll", "--uavs", "0"], "--uavs: expected 1 to 2000"),
    (["enroll", "--uavs", "5", "--ledger-peers", "3"], "--ledger-peers: expected 0 or 4 to 10"),
    (["enroll", "--uavs", "5", "--ledger-peers", "4"], "needs --regions 1 or more"),
    (["enroll", "--uavs", "5", "--router-hosts", "a b"], "--router-hosts: expected IP addresses or DNS names"),
    (["uav", "--id", "3", "--connect", "tls/127.0.0.1:9", "--identity", "{missing}"], "is not a directory"),
    (["uav", "--id", "4", "--connect", "tls/127.0.0.1:9", "--identity", "{dep}/uav-3"], "is 'uav-3', not 'uav-4'"),
    (["world", "--connect", "tls/127.0.0.1:9", "--identity", "{dep}/uav-3"], "not a world identity"),
    (["region", "--region", "0", "--index", "1", "--connect", "tls/127.0.0.1:9", "--identity", "{dep}/region-0-0"],
     "not 'region-0-1'"),
    (["router", "--listen", "tcp/127.0.0.1:9", "--identity", "{dep}/router-0"], "every endpoint is tls/HOST:PORT"),
    (["ledger-peer", "--index", "1", "--connect", "tls/127.0.0.1:9", "--identity", "{dep}/ledger-0"],
     "--index 1: the identity is ledger-0"),
    (["enroll", "--uavs", "5", "--out", "{dep}"], "exists and is not an empty directory"),
])
def test_bad_role_command_lines_get_one_line_and_exit_2(deployment, tmp_path, args, says):
    from conftest import run_hfgat

    d, _ = deployment
    args = [x.format(dep=d, missing=tmp_path / "missing") for x in args]
    if args[0] == "enroll" and "--out" not in args:
        args += ["--out", str(tmp_path / "new")]
    before = sorted(p.name for p in d.iterdir())
    r = run_hfgat(*args, timeout=60)
    assert r.returncode == 2 and says in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert sorted(p.name for p in d.iterdir()) == before and not (tmp_path / "new").exists()


@pytest.mark.parametrize("mode", ["tcp", "tls", "tls+acl"])
def test_the_security_benchmark_measures_every_transport_without_loss(deployment, mode):
    """``hfgat bench security``'s message measurement: a UAV's action answered by the
    world's observation through one router, on each transport; nothing is lost."""
    from hfgat.bench.security import _messages

    got = _messages(mode, deployment[0], rounds=50, burst=300, size=200)
    assert got["lost_round_trips"] == 0 and got["burst_delivered"] == 300
    assert got["round_trip_ms"]["n"] == 50 and got["round_trip_ms"]["p50"] > 0


def test_the_world_and_uavs_take_only_a_stop_or_done_signed_by_its_key():
    """The receive paths of ``ctl/stop`` (the world) and ``ctl/done`` (a per-role UAV and
    an enrolled ledger peer):
    garbage, an unsigned message and one signed by another key are dropped and counted,
    never raised, and do not stop; the right signature stops."""
    import threading

    from hfgat import wire
    from hfgat.control import ControlKey
    from agents.agent import _on_done
    from ledger.meter import Meter
    from ledger.peer import _on_done as peer_done
    from sim_world.process import _on_stop

    base = "hfgat/x"
    right, other = ControlKey.generate(base), ControlKey.generate(base)
    verifier = ControlKey(base, right.public_hex)
    done = wire.Done("operator", "stopped", "")
    bad = [b"\xc1", b"", wire.encode(done), wire.encode(done, other), wire.encode(wire.Start("x", (0,)), right)]

    class Counter:
        malformed = 0
        cond = threading.Lock()

    class Peer:                          # what the ledger peer's receive path touches
        def __init__(self):
            self.meter = Meter(0, threading.Lock())

        @property
        def malformed(self):
            return self.meter.malformed_by_key["done"]

    for receive, make in ((lambda raw, c, stop: _on_stop(raw, verifier, c, stop), Counter),
                          (lambda raw, c, stop: _on_done(raw, verifier, stop, c), Counter),
                          (lambda raw, c, stop: peer_done(raw, verifier, stop, c), Peer)):
        c, stop = make(), threading.Event()
        for raw in bad:
            receive(raw, c, stop)
        assert c.malformed == len(bad) and not stop.is_set()
        receive(wire.encode(done, right), c, stop)
        assert stop.is_set()
