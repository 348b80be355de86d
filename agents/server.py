"""The UAV process server: a ``multiprocessing`` forkserver that preloaded torch, zenoh
and the agent code, so each UAV process is a cheap fork sharing those pages, about a
tenth of a fresh interpreter that imports torch (docs/design-decisions.md). Zenoh sessions are opened only
after the fork, in the child."""

from __future__ import annotations

import multiprocessing as mp
import os
import sys

from .agent import AgentConfig

PRELOAD = ["agents.server_guard", "numpy", "msgpack", "zenoh", "torch", "agents.agent", "agents.federated", "compliance.entry",
           "agents.warm"]
"""what every UAV imports, loaded once before the forks (a UAV never imports scipy: 1.3 s of
a run's start)"""


def context() -> mp.context.BaseContext:
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(PRELOAD)
    return ctx


def start() -> None:
    """Start the fork server of ``context()`` now (it preloads in its own process), not
    at the first UAV. It is given this process's pid under PARENT_ENV, so that its first
    preloaded module (``agents.server_guard``) makes it end with this process."""
    from multiprocessing import forkserver

    from hfgat.proc import PARENT_ENV

    prev = os.environ.get(PARENT_ENV)
    os.environ[PARENT_ENV] = str(os.getpid())
    try:
        forkserver.ensure_running()
    finally:
        if prev is None:
            os.environ.pop(PARENT_ENV, None)
        else:
            os.environ[PARENT_ENV] = prev


def _release_forkserver() -> None:
    """In a UAV just forked by the forkserver: close the write end of the server's "alive"
    pipe that CPython hands every child (so that the server lives on while any process that
    could ask it for a fork does). A UAV never asks, and holding it keeps the server, the
    UAV's parent, alive after the launcher is killed with SIGKILL: the server ends only at
    EOF on that pipe, and a UAV's parent-death signal (``die_with_parent``) only when the
    server ends, so each waited on the other and every UAV, the server and the resource
    tracker outlived the launcher. Closed here, the launcher holds the last write end: its
    death ends the server, and the server's death each UAV. The server's pid goes in
    PARENT_ENV, so a UAV whose server ended before it asked for the signal stops as well."""
    from multiprocessing import forkserver

    from hfgat.proc import PARENT_ENV

    os.environ[PARENT_ENV] = str(os.getppid())
    fd = getattr(forkserver._forkserver, "_forkserver_alive_fd", None)
    if fd is not None:
        forkserver._forkserver._forkserver_alive_fd = None
        try:
            os.close(fd)
        except OSError:
            pass


def _child(cfg: AgentConfig, log_path: str | None) -> None:
    _release_forkserver()
    if log_path:
        fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        os.dup2(fd, 2)
        os.close(fd)
        sys.stderr = os.fdopen(2, "w", buffering=1, closefd=False)
    from .agent import main

    sys.exit(main(cfg))


def spawn(ctx: mp.context.BaseContext, cfg: AgentConfig, log_path: str | None = None) -> mp.process.BaseProcess:
    p = ctx.Process(target=_child, args=(cfg, log_path), name=f"uav-{cfg.uav}", daemon=False)
    p.start()
    return p


def stop_server() -> None:
    """Stop the forkserver process (its children have been stopped before)."""
    from multiprocessing import forkserver

    stopper = getattr(forkserver._forkserver, "_stop", None)
    if stopper is not None:
        stopper()


__all__ = ["context", "start", "spawn", "stop_server"]
