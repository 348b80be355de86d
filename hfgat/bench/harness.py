"""The harness every benchmark family shares: where a result came from (provenance),
writing it (NAME.json, and a figure NAME.png beside it), and the machine: CPU pinning,
the CPUs this process may use, the host's CPU time by state, a process's CPU time, the
TCP bytes through a port, a yardstick of a core's speed, and a mean that skips gaps."""

from __future__ import annotations

import datetime
import json
import os
import platform
import re
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

ROOT = Path(__file__).resolve().parents[2]
"""the checkout whose commit a result names"""


def provenance(root: Path | None = None) -> dict:
    """When and from what code a result was written: the UTC time, the git commit of this
    checkout (and whether its code had uncommitted changes, result files aside; None
    outside a git checkout), the
    Python version and the host's CPU count."""
    root = root or ROOT
    commit = dirty = None
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                                timeout=10).stdout.strip() or None
        if commit:
            # the code's changes: result files written by an earlier benchmark do not count
            dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".",
                                         ":(exclude)bench/results"], cwd=root,
                                        capture_output=True, text=True, timeout=10).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        pass
    return {"written_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "git_commit": commit, "uncommitted_changes": dirty, "python": platform.python_version(),
            "cpus": os.cpu_count()}


def save_json(doc: dict, out: Path, name: str) -> Path:
    """NAME.json under ``out`` (made if missing): ``doc``, given its ``provenance`` first."""
    out.mkdir(parents=True, exist_ok=True)
    doc["provenance"] = provenance()
    path = out / f"{name}.json"
    path.write_text(json.dumps(doc, indent=1))
    return path


def fly(opts) -> dict:
    """One mission of a benchmark (``hfgat run`` with ``opts``, a RunOptions): its results.
    A mission stopped by SIGINT or SIGTERM stops the benchmark (KeyboardInterrupt: the CLI
    says "interrupted" and exits 130) rather than leave it to read results it has not."""
    from ..launcher import Launcher

    res = Launcher(opts).run()
    if res.get("end_reason") == "interrupted":
        raise KeyboardInterrupt
    return res


def write_results(doc: dict, out: Path, name: str, figure) -> dict:
    """NAME.json and NAME.png under ``out`` (with ``provenance``); the targets on the terminal."""
    doc = dict(doc)
    path = save_json(doc, out, name)
    figure(doc, out / f"{name}.png")
    print(json.dumps(doc["targets"], indent=1))
    print(f"wrote {path} and {out / (name + '.png')}")
    return doc


def mean_of(values) -> float | None:
    """The mean of the values that are not None, to 4 places; None if there are none."""
    v = [x for x in values if x is not None]
    return round(float(np.mean(v)), 4) if v else None


class OnCores:
    """Run what is started inside on the first ``n`` CPUs this process may use (Linux
    affinity, inherited by the processes it starts: the router and the peers), and give the
    process its CPUs back after; ``n`` None: leave the affinity alone."""

    def __init__(self, n: int | None) -> None:
        self.n, self.saved = n, None

    def __enter__(self) -> "OnCores":
        if self.n is not None:
            self.saved = os.sched_getaffinity(0)
            os.sched_setaffinity(0, sorted(self.saved)[:self.n])
        return self

    def __exit__(self, *exc) -> None:
        if self.saved is not None:
            os.sched_setaffinity(0, self.saved)


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def host_cpu() -> list[int] | None:
    """The machine's CPU time so far, per state (user nice system idle iowait irq softirq
    steal ...), from /proc/stat's first line; None where there is none (not Linux)."""
    try:
        with open("/proc/stat") as f:
            return [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None


def host_shares(a: list[int] | None, b: list[int] | None) -> dict:
    """Shares of the machine's CPU time between two host_cpu readings: idle, and stolen
    by the hypervisor (a virtual CPU that the host does not run: on this VM a few percent
    of steal came with the slowest consensus runs)."""
    if not a or not b or len(a) < 8 or len(b) < 8 or sum(b) <= sum(a):
        return {}
    total = sum(b) - sum(a)
    return {"idle_percent": round(100.0 * (b[3] - a[3]) / total, 2),
            "steal_percent": round(100.0 * (b[7] - a[7]) / total, 2)}


def proc_cpu_s(pids: list[int]) -> float:
    """User + system CPU seconds of the processes so far (Linux /proc)."""
    tick = os.sysconf("SC_CLK_TCK")
    total = 0
    for pid in pids:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        total += int(fields[11]) + int(fields[12])      # utime, stime (fields 14, 15)
    return total / tick


def tcp_bytes_at_port(port: int) -> tuple[int, int] | None:
    """Bytes received and sent, summed over the established TCP connections whose local
    port is ``port`` (a router's accepted connections), from the kernel's tcp_info
    (``ss -ti``); None where ``ss`` is missing or does not report them."""
    if shutil.which("ss") is None:
        return None
    out = subprocess.run(["ss", "-tinHO", "state", "established", "sport", "=", f":{port}"],
                         capture_output=True, text=True).stdout
    lines = [ln for ln in out.splitlines() if ln.strip()]
    if not lines:
        return None

    def field(name: str, line: str) -> int:      # ss leaves a counter out while it is 0
        m = re.search(rf"\b{name}:(\d+)", line)
        return int(m.group(1)) if m else 0

    return sum(field("bytes_received", ln) for ln in lines), sum(field("bytes_sent", ln) for ln in lines)


def speed_yardstick() -> dict:
    """What this machine does per unit of time right now, for reading a timing against:
    Ed25519 verifications through OpenSSL (the peers verify every event's signature, through
    libsodium) and a pure-Python loop (the interpreter's speed), each the best of 3 short
    runs on one core: it says how fast a core is, not how busy the other one is."""
    key = Ed25519PrivateKey.from_private_bytes(bytes(32))
    pub, msg = key.public_key(), b"yardstick" * 20
    sig = key.sign(msg)
    best_verify = best_loop = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(300):
            pub.verify(sig, msg)
        best_verify = min(best_verify, (time.perf_counter() - t0) / 300 * 1e6)
        t0 = time.perf_counter()
        acc = 0
        for i in range(200_000):
            acc += i & 7
        best_loop = min(best_loop, (time.perf_counter() - t0) * 1e3)
    return {"ed25519_verify_us": round(best_verify, 2), "python_loop_200k_ms": round(best_loop, 2)}
