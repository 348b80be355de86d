import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


NO_SKIP = "HFGAT_NO_SKIP"
"""set (to anything but "" or "0") where every test must run, as in CI (``.ci/run``): a
skipped test then fails, naming itself and why it skipped. Unset, skips stay skips."""


def _no_skip() -> bool:
    return os.environ.get(NO_SKIP, "") not in ("", "0")


def _skip_reason(report) -> str:
    lr = report.longrepr
    if isinstance(lr, tuple) and len(lr) == 3:      # (path, lineno, reason)
        return f"{lr[2].removeprefix('Skipped: ')} ({lr[0]}:{lr[1]})"
    return str(lr)


def _fail_skip(report, what: str) -> None:
    reason = _skip_reason(report)
    report.outcome = "failed"
    report.longrepr = f"{NO_SKIP}=1: {what} {report.nodeid} was skipped, and every test must run here: {reason}"
    report.hfgat_no_skip = True


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if _no_skip() and report.skipped and not hasattr(report, "wasxfail"):
        _fail_skip(report, "test")


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    outcome = yield
    report = outcome.get_result()
    if _no_skip() and report.skipped:     # a module-level pytest.skip / importorskip
        _fail_skip(report, "module")


def pytest_report_teststatus(report, config):
    # a skip turned into a failure is a failed test, not an error in its setup
    if getattr(report, "hfgat_no_skip", False) and report.when in ("setup", "call"):
        return "failed", "F", "FAILED"
    return None


def pytest_sessionfinish(session, exitstatus):
    # no tests collected must fail, never pass silently
    if exitstatus == 5:
        session.exitstatus = 1


def hfgat_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "hfgat", *args]


def run_hfgat(*args: str, timeout: float = 240.0) -> subprocess.CompletedProcess:
    """Run the real CLI in its own process group; kill the group on timeout."""
    p = subprocess.Popen(hfgat_cmd(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         cwd=ROOT, start_new_session=True)
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        out, err = p.communicate()
        raise AssertionError(f"hfgat {' '.join(args)} timed out\nstdout:\n{out}\nstderr:\n{err}")
    return subprocess.CompletedProcess(p.args, p.returncode, out, err)


def alive(pid: int) -> bool:
    """True if pid exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def wait_for(cond, timeout: float, what: str, interval: float = 0.05):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = cond()
        if v:
            return v
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def start_background(out, *extra):
    """`hfgat run --out OUT ...` in the background, in its own process group."""
    return subprocess.Popen(hfgat_cmd("run", "--out", str(out), "--no-figures", *extra), cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)


def _state(out):
    try:
        return json.loads((out / "run.json").read_text()).get("state")
    except (OSError, ValueError):
        return None


def wait_started(p, out, timeout=90):
    """Until the launcher says the mission runs (every process ready, start sent)."""
    wait_for(lambda: _state(out) == "running" or p.poll() is not None, timeout, "the mission to start")
    assert p.poll() is None, p.communicate()


def run_acting(out, args, act, timeout: float = 180.0):
    """`hfgat run --out OUT ARGS` in the background; once the mission runs, ``act(out)``;
    then wait for the run to end (its process group is killed if anything fails).
    (process, what ``act`` returned, stdout, stderr)."""
    p = start_background(out, *args)
    try:
        wait_started(p, out)
        acted = act(out)
        stdout, stderr = p.communicate(timeout=timeout)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    return p, acted, stdout, stderr


def run_killing_uav(out, uav: int, after_s: float, *extra, timeout: float = 120.0):
    """`hfgat run` in the background; SIGKILL UAV ``uav``'s process ``after_s`` seconds
    into the mission; wait for the run to end. (process, its pid, stdout, stderr)."""
    def kill(out):
        victim = json.loads((out / "pids.json").read_text())["uavs"][str(uav)]
        time.sleep(after_s)
        os.kill(victim, signal.SIGKILL)
        return victim

    return run_acting(out, extra, kill, timeout)


@pytest.fixture
def shm_before():
    return set(os.listdir("/dev/shm")) if os.path.isdir("/dev/shm") else set()
