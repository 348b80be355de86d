"""Process plumbing shared by every entry point: stop signals, parent-death signal,
per-process seeds, PSS readings."""

from __future__ import annotations

import ctypes
import faulthandler
import hashlib
import os
import queue
import signal
import threading

_PR_SET_PDEATHSIG = 1
PARENT_ENV = "HFGAT_PARENT_PID"
"""set by a spawner (``child_env``) to its pid, read (and removed) by ``die_with_parent``"""


class SignalRelay:
    """SIGINT and SIGTERM call ``callback(signum)`` on a thread of their own. A Python
    signal handler runs in the main thread between two bytecodes, possibly inside a lock
    that thread holds: a handler that sets a ``threading.Event`` the main thread waits on
    deadlocks when the signal comes while that thread is inside the event's (non-reentrant)
    lock, or when a second signal comes while the first handler is in it (a ledger peer
    sent SIGTERM twice in its first second hung so). The handler here only writes the
    signal's number to a pipe (no lock, async-signal-safe); the relay thread reads it and
    calls back. ``restore`` puts the previous handlers back and ends the thread."""

    def __init__(self, callback, signals: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM)) -> None:
        self._r, self._w = os.pipe()
        os.set_blocking(self._w, False)
        self.prev = {s: signal.getsignal(s) for s in signals}
        threading.Thread(target=self._relay, args=(callback,), name="signal-relay", daemon=True).start()
        for s in signals:
            signal.signal(s, self._handler)

    def _handler(self, signum, frame) -> None:  # noqa: ARG002
        try:
            os.write(self._w, bytes([signum]))
        except OSError:
            pass        # the pipe is full (a flood of signals: one is enough) or closed

    def _relay(self, callback) -> None:
        try:
            while chunk := os.read(self._r, 64):
                for signum in chunk:
                    callback(signum)
        finally:
            os.close(self._r)

    def restore(self) -> None:
        for s, h in self.prev.items():
            signal.signal(s, h)
        os.close(self._w)


def inbox() -> queue.Queue:
    """A queue that Zenoh callbacks fill and a main loop drains, waiting with a timeout.
    Not ``queue.SimpleQueue``: on CPython 3.11 its ``get(timeout=...)``, interrupted by a
    signal whose handler ends past the deadline, retries with a negative timeout, which
    waits forever; a UAV sent SIGTERM near the end of its 0.2 s wait then never saw its
    stop event. ``queue.Queue`` waits on a lock whose timed acquire handles that case."""
    return queue.Queue()


STOP_GRACE_S = 30.0
"""after a stop signal, a process still running this much later exits at once: a main
thread stuck in one long computation never polls the stop event, and nobody SIGKILLs a
child whose parent died (its parent-death signal is a SIGTERM)"""


def install_stop_handlers(grace_s: float = STOP_GRACE_S) -> threading.Event:
    """SIGINT and SIGTERM set the returned event (from ``SignalRelay``'s thread); the main
    loop polls it and exits cleanly, or is ended ``grace_s`` later (exit code 143)."""
    stop = threading.Event()
    # a process still running at the end of its grace period is sent SIGUSR1 before its
    # SIGKILL: its Python stacks go to its log, so the hang can be read afterwards
    faulthandler.register(signal.SIGUSR1, all_threads=True)

    def _stop(signum):  # noqa: ARG001
        if not stop.is_set():
            stop.set()
            t = threading.Timer(grace_s, os._exit, args=(143,))
            t.daemon = True
            t.start()

    SignalRelay(_stop)
    return stop


def child_env(env: dict | None = None) -> dict:
    """The environment for a child process that calls ``die_with_parent``: ``env`` (default
    this process's) with this process's pid under PARENT_ENV."""
    return {**(os.environ if env is None else env), PARENT_ENV: str(os.getpid())}


def die_with_parent(sig: int = signal.SIGTERM) -> None:
    """Ask Linux to send ``sig`` to this process when its parent exits (no orphans even
    if the launcher is killed with SIGKILL). A no-op where prctl is unavailable. A parent
    that died before this call sends nothing (the process was already an orphan): where
    the spawner gave its pid (``child_env``), a process whose parent is no longer that one
    sends ``sig`` to itself. The variable is removed, so this process's own children do
    not take it for their parent's."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
    except (OSError, AttributeError):
        pass
    spawner = os.environ.pop(PARENT_ENV, "")
    if spawner.isdigit() and os.getppid() != int(spawner):
        os.kill(os.getpid(), sig)


def exit_interrupted(signum=None, frame=None) -> None:  # noqa: ARG001
    """A SIGINT handler for while a command only loads and checks (nothing has started):
    end at once with the exit of a later Ctrl-C, without running the exit handlers of an
    interpreter whose imports the signal cut short (an import of torch interrupted by a
    KeyboardInterrupt makes Python end by SIGINT, whatever the command returned)."""
    os.write(2, b"hfgat: interrupted\n")
    os._exit(130)


def derive_seed(root: int, role: str, ident: int | str = 0) -> int:
    """A 63-bit seed for one process, from the run's root seed, its role and its id."""
    h = hashlib.blake2b(f"{int(root)}/{role}/{ident}".encode(), digest_size=8).digest()
    return int.from_bytes(h, "big") >> 1


def pss_mb(pid: int) -> float | None:
    """Proportional set size of a live process in MB (from smaps_rollup), None if gone."""
    try:
        with open(f"/proc/{pid}/smaps_rollup") as f:
            for line in f:
                if line.startswith("Pss:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def cpu_s(pid: int) -> float | None:
    """User + system CPU seconds a live process has used so far (from /proc), None if gone."""
    import os

    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def send_signal(pid: int, sig: int) -> None:
    """Signal a process; one that has exited meanwhile is not an error."""
    import os

    try:
        os.kill(pid, sig)
    except ProcessLookupError:
        pass


def stop_processes(procs: list, timeout: float = 10.0) -> None:
    """SIGTERM ``subprocess.Popen`` children, the first one last and only once the others
    have exited (by convention the router the others talk through: a ledger peer, for
    one, still co-signs and stores for the others while it stops), and SIGKILL what does
    not exit in time."""
    import subprocess

    for group in (procs[1:], procs[:1]):
        for p in group:
            if p.poll() is None:
                send_signal(p.pid, signal.SIGTERM)
        for p in group:
            try:
                p.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
