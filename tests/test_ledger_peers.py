"""Integration: ledger peer processes reach one order over Zenoh gossip."""

import json
import subprocess
import sys
import time

import msgpack
import pytest

from conftest import ROOT, wait_for

pytestmark = pytest.mark.slow


def test_four_peer_processes_order_submitted_transactions_identically(tmp_path):
    import zenoh

    from hfgat.keys import Keys
    from hfgat.proc import stop_processes
    from hfgat.zconf import client_config, free_port, tcp_endpoint, wait_port

    port = free_port()
    ep = tcp_endpoint("127.0.0.1", port)
    procs = []
    try:
        procs.append(subprocess.Popen([sys.executable, "-m", "hfgat.router", "--listen", ep, "--run", "ledgertest"],
                                      cwd=ROOT, start_new_session=True))
        wait_port("127.0.0.1", port, 20)
        n = 4
        for i in range(n):
            cfg = tmp_path / f"peer{i}.json"
            cfg.write_text(json.dumps({"run": "ledgertest", "connect": [ep], "index": i, "peers": n, "seed": 7,
                                       "out": str(tmp_path)}))
            procs.append(subprocess.Popen([sys.executable, "-m", "ledger", "--config", str(cfg)], cwd=ROOT,
                                          start_new_session=True, stderr=open(tmp_path / f"peer{i}.log", "w")))
        keys = Keys("ledgertest")
        got = {i: [] for i in range(n)}

        def on_order(sample):
            m = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
            got[m["peer"]].append((m["index"], m["tx"]))

        with zenoh.open(client_config([ep])) as s:
            alive = set()
            ls = s.liveliness().declare_subscriber(keys.alive("ledger", "*"), lambda x: alive.add(str(x.key_expr)),
                                                   history=True)
            sub = s.declare_subscriber(f"{keys.base}/ledger/ordered/*", on_order)
            wait_for(lambda: len(alive) == n, 60, "4 ledger peers")
            txs = [f"quarantine uav {k}".encode() for k in range(20)]
            for k, tx in enumerate(txs):
                s.put(f"{keys.base}/ledger/submit/{k % n}", tx)   # through any one peer
                time.sleep(0.02)
            wait_for(lambda: all(len(got[i]) >= len(txs) for i in range(n)), 60, "every peer to order every transaction")
            sub.undeclare()
            ls.undeclare()
        orders = [[tx for _, tx in sorted(got[i])][:len(txs)] for i in range(n)]
        assert all(o == orders[0] for o in orders)
        assert sorted(orders[0]) == sorted(txs)
    finally:
        stop_processes(procs)
    res = [json.loads((tmp_path / f"ledger-{i}.json").read_text()) for i in range(4)]
    lat = [x for r in res for x in r["consensus_latency_ms"]]
    assert lat and all(r["forkers"] == [] for r in res)


def test_ledger_peer_command_line_errors_exit_2():
    from conftest import run_hfgat

    r = run_hfgat("ledger-peer", "--run", "x", "--connect", "tcp/127.0.0.1:1", "--index", "5", "--peers", "4", timeout=60)
    assert r.returncode == 2 and "index" in r.stderr
    r = run_hfgat("ledger-peer", "--run", "bad/run", "--connect", "tcp/127.0.0.1:1", "--index", "0", "--peers", "4",
                  timeout=60)
    assert r.returncode == 2 and "run id" in r.stderr
