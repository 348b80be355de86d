"""Real packet loss between real hosts: a ledger peer in its own network namespace, 10 %
of the packets it receives dropped by nftables, still reaches the same order as the
peers outside. Namespaces and rules are removed afterwards, also on failure."""

import json
import subprocess
import sys
import time

import msgpack
import pytest

from conftest import ROOT, wait_for
from hfgat import netfault

pytestmark = pytest.mark.slow
# skipped, saying why, without root, `ip` or `nft` (CI installs them and fails a skip:
# tests/conftest.py, HFGAT_NO_SKIP)
needs_netfault = pytest.mark.skipif(netfault.available() is not None, reason=str(netfault.available()))


def _ours():
    ns = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    nft = subprocess.run(["nft", "list", "tables"], capture_output=True, text=True).stdout
    return [x for x in (ns + nft).split() if x.startswith(netfault.PREFIX)]


@needs_netfault
def test_a_peer_behind_10_percent_ingress_loss_still_orders_with_the_rest(tmp_path):
    import zenoh

    from hfgat.keys import Keys
    from hfgat.proc import stop_processes
    from hfgat.zconf import client_config, free_port, tcp_endpoint, wait_port

    before = _ours()
    n, run = 4, "nsloss"
    port = free_port()
    procs = []
    got = {i: [] for i in range(n)}
    try:
        with netfault.host(1) as h:
            procs.append(subprocess.Popen([sys.executable, "-m", "hfgat.router", "--listen", tcp_endpoint("127.0.0.1", port),
                                           "--listen", tcp_endpoint(h.gateway, port), "--run", run], cwd=ROOT,
                                          start_new_session=True))
            wait_port("127.0.0.1", port, 20)
            for i in range(n):
                inside = i == n - 1
                ep = tcp_endpoint(h.gateway if inside else "127.0.0.1", port)
                cfg = tmp_path / f"peer{i}.json"
                cfg.write_text(json.dumps({"run": run, "connect": [ep], "index": i, "ledger": {"peers": n}, "seed": 5,
                                           "out": str(tmp_path)}))
                argv = [sys.executable, "-m", "ledger", "--config", str(cfg)]
                procs.append(subprocess.Popen(h.cmd(*argv) if inside else argv, cwd=ROOT, start_new_session=True,
                                              stderr=open(tmp_path / f"peer{i}.log", "w")))
            with netfault.ingress_loss(10.0, ns=h.ns) as table:
                keys = Keys(run)
                with zenoh.open(client_config([tcp_endpoint("127.0.0.1", port)])) as s:
                    alive = set()
                    ls = s.liveliness().declare_subscriber(keys.alive("ledger", "*"),
                                                           lambda x: alive.add(str(x.key_expr)), history=True)
                    sub = s.declare_subscriber(keys.ledger_ordered("*"), lambda x: (
                        lambda m: got[m["peer"]].append((m["index"], m["tx"])))(msgpack.unpackb(x.payload.to_bytes(),
                                                                                                 raw=False)))
                    wait_for(lambda: len(alive) == n, 60, "4 ledger peers (one behind the lossy link)")
                    txs = [f"coordinator region=0 uav={k}".encode() for k in range(20)]
                    for k, tx in enumerate(txs):
                        s.put(keys.ledger_submit(k % n), tx, congestion_control=zenoh.CongestionControl.BLOCK)
                        time.sleep(0.03)
                    wait_for(lambda: all(len(got[i]) >= len(txs) for i in range(n)), 90,
                             "every peer, the lossy one included, to order every transaction")
                    sub.undeclare()
                    ls.undeclare()
                drops = subprocess.run(h.cmd("nft", "list", "table", "inet", table), capture_output=True,
                                       text=True).stdout
            stop_processes(procs)
            procs = []
    finally:
        stop_processes(procs)
    orders = [[tx for _, tx in sorted(got[i])][:20] for i in range(n)]
    assert all(o == orders[0] for o in orders)
    assert sorted(orders[0]) == sorted(txs)
    packets = [int(w) for line in drops.splitlines() if "counter packets" in line
               for w in [line.split("packets")[1].split()[0]]]
    assert packets and packets[0] > 0, f"no packet was dropped:\n{drops}"
    assert _ours() == before   # namespace and rules gone


@needs_netfault
def test_cleanup_removes_what_a_killed_run_left_behind():
    subprocess.run(["ip", "netns", "add", f"{netfault.PREFIX}-stale1"], check=True)
    subprocess.run(["nft", "add", "table", "inet", f"{netfault.PREFIX}_stale1"], check=True)
    try:
        gone = netfault.cleanup_stale()
        assert f"{netfault.PREFIX}-stale1" in gone and f"{netfault.PREFIX}_stale1" in gone
        assert not [x for x in _ours() if "stale1" in x]
    finally:
        subprocess.run(["ip", "netns", "del", f"{netfault.PREFIX}-stale1"], capture_output=True)
        subprocess.run(["nft", "delete", "table", "inet", f"{netfault.PREFIX}_stale1"], capture_output=True)


def test_ingress_loss_rejects_a_bad_share():
    with pytest.raises(ValueError, match="percent"):
        with netfault.ingress_loss(120.0):
            pass


def _links():
    out = subprocess.run(["ip", "-o", "link", "show"], capture_output=True, text=True).stdout
    return [line.split(":")[1].strip() for line in out.splitlines() if f" {netfault.PREFIX}a" in line]


@needs_netfault
@pytest.mark.slow
def test_per_role_uavs_on_three_boards_fly_through_rate_limits_and_loss(tmp_path):
    """Issue 20, item 5: the router, the world and the servers on the base station, one
    UAV on each of three boards (network namespaces behind 2 Mbit/s token buckets, the
    last also losing 5 % of what it receives), every process started alone with its
    identity. The mission ends collision-free with every observation answered, the world
    gathers every process's report over the bus, each board's traffic is in the results,
    and nothing of the network is left."""
    from hfgat.bench.boards import run_boards

    before = _ours(), _links()
    doc = run_boards(tmp_path, boards=3, uavs_per_board=1, kbit=2000, loss_percent=5.0, duration=10.0)
    assert doc["targets"] == {"collision_free": True, "every_observation_answered": True,
                              "every_process_ended_by_itself": True, "every_report_gathered": True}, doc
    traffic = doc["board_traffic"]
    assert [b["uavs"] for b in traffic] == [[0], [1], [2]]
    assert all(b["sent_bytes"] > 10_000 and b["received_bytes"] > 10_000 for b in traffic)
    assert (tmp_path / "boards.png").stat().st_size > 0
    assert (_ours(), _links()) == before


@needs_netfault
def test_a_failed_board_run_leaves_no_namespace_or_rule(tmp_path):
    """The world refuses a scenario it cannot load and exits at once: the run reports it,
    and the namespaces, qdiscs and nftables tables are gone all the same."""
    from hfgat.bench.boards import run_boards

    before = _ours(), _links()
    doc = run_boards(tmp_path, boards=3, uavs_per_board=1, duration=5.0, scenario="no-such-scenario")
    assert doc["exit_codes"]["world"] == 2 and doc["targets"]["collision_free"] is False
    assert (_ours(), _links()) == before
