"""Integration: `hfgat run` stopped from outside (SIGINT, SIGTERM) or killed (SIGKILL).

The processes checked are found from outside, by walking /proc/<pid>/stat parent links
down from the launcher just before the signal, not from the launcher's own pids.json
(which leaves out the ledger peers and the multiprocessing resource tracker). This test
process is a child subreaper while a run lives, so a process that outlives its parent is
re-parented here instead of to init, and one started after the snapshot is found too."""

import ctypes
import json
import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager

import pytest

from conftest import ROOT, alive, start_background, wait_started

pytestmark = pytest.mark.slow

SWARM = ("--scenario", "swap", "--uavs", "8", "--duration", "60")   # federated learning on: regional servers run
LEDGER = ("--ledger-peers", "4")
_PR_SET_CHILD_SUBREAPER = 36


def _table() -> dict[int, tuple[int, str]]:
    """Every live (not zombie) process: pid -> (parent pid, command line)."""
    procs = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                state, ppid = f.read().rsplit(")", 1)[1].split()[:2]
            with open(f"/proc/{d}/cmdline", "rb") as f:
                cmd = f.read().replace(b"\0", b" ").decode(errors="replace").strip()
        except (OSError, ValueError):
            continue
        if state != "Z":
            procs[int(d)] = (int(ppid), cmd)
    return procs


def descendants(root: int) -> dict[int, str]:
    """pid -> command line of every live descendant of ``root``, from /proc parent links."""
    table = _table()
    kids: dict[int, list[int]] = {}
    for pid, (ppid, _) in table.items():
        kids.setdefault(ppid, []).append(pid)
    found, stack = {}, [root]
    while stack:
        for c in kids.get(stack.pop(), []):
            found[c] = table[c][1]
            stack.append(c)
    return found


def roles(tree: dict[int, str], launcher: int) -> dict[str, list[int]]:
    """The run's processes by role, from their command lines (the UAVs are forks of the
    forkserver, with its command line)."""
    table = _table()
    by: dict[str, list[int]] = {}
    for pid, cmd in tree.items():
        if "-m hfgat.router" in cmd:
            r = "router"
        elif "-m sim_world" in cmd:
            r = "world"
        elif "-m regional_server" in cmd:
            r = "region"
        elif "-m ledger" in cmd:
            r = "ledger"
        elif "multiprocessing.resource_tracker" in cmd:
            r = "resource_tracker"
        elif "multiprocessing.forkserver" in cmd:
            r = "forkserver" if table.get(pid, (launcher,))[0] == launcher else "uav"
        else:
            r = "other"
        by.setdefault(r, []).append(pid)
    return by


@contextmanager
def subreaper():
    """This process as child subreaper: orphans of the run come here, not to init; the
    ones that ended are reaped on the way out."""
    libc = ctypes.CDLL(None, use_errno=True)
    assert libc.prctl(_PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) == 0, os.strerror(ctypes.get_errno())
    try:
        yield
    finally:
        libc.prctl(_PR_SET_CHILD_SUBREAPER, 0, 0, 0, 0)


def _reap(pids) -> None:
    for pid in pids:
        try:
            os.waitpid(pid, os.WNOHANG)
        except ChildProcessError:
            pass


def _left(tree: dict[int, str], before: set[int]) -> dict[int, str]:
    """What of the run still lives: a process of the snapshot, or a new descendant of this
    one (a process that outlived its parent comes here)."""
    mine = {pid: cmd for pid, cmd in descendants(os.getpid()).items() if pid not in before}
    return {**{pid: cmd for pid, cmd in tree.items() if alive(pid)}, **mine}


def _wait_gone(tree, before, timeout: float) -> dict[int, str]:
    deadline = time.monotonic() + timeout
    while (left := _left(tree, before)) and time.monotonic() < deadline:
        time.sleep(0.1)
    return left


def _start(out, *extra):
    """A started run (mission running for a second) and its process tree just then."""
    p = start_background(out, *SWARM, *extra)
    return p, _tree_of_started(p, out, extra)


def _tree_of_started(p, out, extra):
    """Once the mission runs (for a second), the run's process tree, every role in it."""
    wait_started(p, out)
    time.sleep(1.0)
    tree = descendants(p.pid)
    by = roles(tree, p.pid)
    ledger = 4 if "--ledger-peers" in extra else 0
    want = {"router": 1, "world": 1, "region": 2, "ledger": ledger, "forkserver": 1, "uav": 8, "resource_tracker": 1}
    got = {r: len(by.get(r, [])) for r in want}
    assert got == want and not by.get("other"), (by, tree)
    # what the launcher's own pids.json names is a part of it (it has no ledger peers)
    pids = json.loads((out / "pids.json").read_text())
    named = {pids["launcher"], pids["forkserver"], *pids["routers"], *pids["world"], *pids["regions"].values(),
             *pids["uavs"].values()}
    assert named - {p.pid} <= set(tree), (named, tree)
    return tree


def _stop(p, sig, start, before):
    """``start()`` -> the run's process tree; then ``sig`` to the launcher and wait for it.
    (its stderr, seconds from the signal to its exit, what of the run was left 5 s later)."""
    tree = {}
    try:
        tree = start()
        t = time.monotonic()
        p.send_signal(sig)
        _, stderr = p.communicate(timeout=60)
        took = time.monotonic() - t
        left = _wait_gone(tree, before, 5.0)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
        _reap(tree)
    return stderr, took, left


def _show(left: dict[int, str]) -> str:
    return "\n".join(f"  {pid}: {cmd[:140]}" for pid, cmd in sorted(left.items()))


@pytest.mark.parametrize("sig,extra", [
    (signal.SIGINT, ("--clock", "realtime")),
    (signal.SIGTERM, ("--clock", "lockstep", *LEDGER)),
], ids=["sigint-realtime", "sigterm-lockstep-ledger"])
def test_a_stop_signal_stops_every_process_and_leaves_nothing(tmp_path, shm_before, sig, extra):
    out = tmp_path / "run"
    before = set(descendants(os.getpid()))
    with subreaper():
        p = start_background(out, *SWARM, *extra)
        stderr, _, left = _stop(p, sig, lambda: _tree_of_started(p, out, extra), before)
    assert p.returncode == 130, stderr
    assert "interrupted" in stderr
    assert not left, f"still running {5.0} s after hfgat run exited on {signal.Signals(sig).name}:\n{_show(left)}"
    assert set(os.listdir("/dev/shm")) - shm_before == set()


def test_a_killed_launcher_leaves_no_process(tmp_path, shm_before):
    """SIGKILL: the launcher cleans nothing up; every process it started (routers, world,
    forkserver and the UAVs forked from it, regional servers, ledger peers, the resource
    tracker) must end by itself (hfgat.proc.die_with_parent)."""
    out = tmp_path / "run"
    before = set(descendants(os.getpid()))
    with subreaper():
        p, tree = _start(out, "--clock", "lockstep", *LEDGER)
        try:
            os.kill(p.pid, signal.SIGKILL)
            p.wait(timeout=10)
            left = _wait_gone(tree, before, 15.0)
        finally:
            rest = _left(tree, before)
            for pid in rest:
                os.kill(pid, signal.SIGKILL)
            time.sleep(0.5 if rest else 0.0)
            _reap({**tree, **rest})
            p.communicate(timeout=10)   # its pipes: EOF only once every holder is gone
    assert p.returncode == -signal.SIGKILL
    assert not left, f"still running 15 s after the launcher was killed:\n{_show(left)}"
    assert set(os.listdir("/dev/shm")) - shm_before == set()


@pytest.mark.parametrize("after_s", [0.3, 0.8, 1.5, 3.0])
def test_sigint_during_start_up_stops_the_run_at_once_and_leaves_nothing(tmp_path, shm_before, after_s):
    """SIGINT while routers, the world, the servers and the UAVs are still starting: the
    run ends within seconds, with 130, and nothing of it is left (issue 18: a swarm of
    100000 once ignored SIGINT for 90 s while it started its routers)."""
    out = tmp_path / "run"
    before = set(descendants(os.getpid()))
    with subreaper():
        p = start_background(out, *SWARM, "--clock", "lockstep", *LEDGER)
        stderr, took, left = _stop(p, signal.SIGINT, lambda: time.sleep(after_s) or descendants(p.pid), before)
    assert p.returncode == 130, stderr
    assert took < 30, took
    assert not left, f"still running 5 s after hfgat run exited on SIGINT at {after_s} s:\n{_show(left)}"
    assert set(os.listdir("/dev/shm")) - shm_before == set()


_HOLDING_LAUNCHER = """
import subprocess, time
from multiprocessing import forkserver
from agents import server
ctx = server.context()
server.start()
first = ctx.Process(target=time.sleep, args=(0,))   # the server has preloaded once it forked
first.start()
first.join()
holder = subprocess.Popen(["sleep", "300"], pass_fds=[forkserver._forkserver._forkserver_alive_fd])
print(forkserver._forkserver._forkserver_pid, holder.pid, flush=True)
time.sleep(300)
"""


def test_the_uav_server_ends_with_its_launcher_whatever_holds_its_alive_pipe():
    """The UAV process server ends when its launcher is killed even while another process
    holds a write end of the server's "alive" pipe (here a sleep given it on purpose), which
    alone would keep it waiting for EOF: it has a parent-death signal of its own
    (agents.server_guard). The CI once found the server and the resource tracker still
    running 15 s after the launcher's SIGKILL, with every UAV gone."""
    before = set(descendants(os.getpid()))
    with subreaper():
        p = subprocess.Popen([sys.executable, "-c", _HOLDING_LAUNCHER], cwd=ROOT, stdout=subprocess.PIPE, text=True,
                             start_new_session=True)
        try:
            server_pid, _holder = map(int, p.stdout.readline().split())
            assert alive(server_pid)
            os.kill(p.pid, signal.SIGKILL)
            p.wait(timeout=10)
            deadline = time.monotonic() + 10.0
            while alive(server_pid) and time.monotonic() < deadline:
                time.sleep(0.05)
            assert not alive(server_pid), "the UAV server outlived its killed launcher"
        finally:
            rest = {pid for pid in descendants(os.getpid()) if pid not in before}
            for pid in rest | ({p.pid} if p.poll() is None else set()):
                os.kill(pid, signal.SIGKILL)
            time.sleep(0.2)
            _reap(rest | {p.pid})
            p.stdout.close()
