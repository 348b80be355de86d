"""A router and ledger peer processes on loopback, for the ledger benchmarks (consensus,
audit overhead)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

from ..proc import child_env, stop_processes
from ..zconf import free_port, tcp_endpoint, wait_port


class PeerNet:
    """A router and ledger peer processes on loopback for the ledger benchmarks."""

    def __init__(self, n: int, run: str, tmp: Path, udp: bool = False, extra: dict | None = None) -> None:
        self.n, self.run, self.tmp = n, run, tmp
        self.port = free_port()
        tcp = tcp_endpoint("127.0.0.1", self.port)
        self.client_ep = tcp
        peer_ep = f"udp/127.0.0.1:{self.port}" if udp else tcp
        listen = ["--listen", tcp] + (["--listen", peer_ep] if udp else [])
        self.procs = [subprocess.Popen([sys.executable, "-m", "hfgat.router", *listen, "--run", run],
                                       start_new_session=True, env=child_env())]
        self.peer_procs = {}
        try:
            wait_port("127.0.0.1", self.port, 20)
            for i in range(n):
                cfg = tmp / f"{run}-peer{i}.json"
                cfg.write_text(json.dumps({"run": run, "connect": [peer_ep], "index": i, "ledger": {"peers": n}, "seed": 1,
                                           "out": str(tmp / run), **((extra or {}).get(i, {}))}))
                p = subprocess.Popen([sys.executable, "-m", "ledger", "--config", str(cfg)], start_new_session=True,
                                     env=child_env(),
                                     stderr=open(tmp / f"{run}-peer{i}.log", "w"))
                self.procs.append(p)
                self.peer_procs[i] = p
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        stop_processes(self.procs)

    def results(self) -> list[dict]:
        return [json.loads(f.read_text()) for f in sorted((self.tmp / self.run).glob("ledger-*.json"))]


def wait_alive(session, keys, want: int, timeout: float = 60.0) -> None:
    """Until ``want`` ledger peers of the run of ``keys`` are alive (their liveliness
    tokens); RuntimeError after ``timeout`` seconds."""
    alive = set()
    ls = session.liveliness().declare_subscriber(keys.alive("ledger", "*"), lambda x: alive.add(str(x.key_expr)),
                                                 history=True)
    end = time.monotonic() + timeout
    while len(alive) < want and time.monotonic() < end:
        time.sleep(0.05)
    ls.undeclare()
    if len(alive) < want:
        raise RuntimeError(f"only {len(alive)} of {want} ledger peers came up")
