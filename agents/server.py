"""The UAV process server: a ``multiprocessing`` forkserver that preloaded torch, zenoh
and the agent code, so each UAV process is a cheap fork (about 12-14 MB PSS instead of
the ~145 MB of a fresh interpreter that imports torch). Zenoh sessions are opened only
after the fork, in the child."""

from __future__ import annotations

import multiprocessing as mp
import os
import sys

from .agent import AgentConfig

PRELOAD = ["numpy", "scipy.spatial", "scipy.stats", "msgpack", "zenoh", "torch", "agents.agent", "agents.federated",
           "agents.compliance", "agents.warm"]


def context() -> mp.context.BaseContext:
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(PRELOAD)
    return ctx


def _child(cfg: AgentConfig, log_path: str | None) -> None:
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


__all__ = ["context", "spawn", "stop_server"]
