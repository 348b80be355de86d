"""One UAV agent process: observation in, decision, action (+ broadcast) out, per tick."""

from __future__ import annotations

import queue
import sys
import time
from dataclasses import dataclass

import numpy as np

from hfgat import wire
from hfgat.errors import WireError
from hfgat.keys import Keys
from hfgat.proc import derive_seed, die_with_parent, install_stop_handlers

from .controller import ControllerParams, choose_velocity
from .perception import NeighbourTable


@dataclass(frozen=True)
class AgentConfig:
    run: str
    """run id"""
    uav: int
    """this UAV's id"""
    connect: tuple[str, ...]
    """Zenoh router endpoints"""
    seed: int
    """root seed of the run"""
    boxes: tuple[tuple[float, ...], ...] = ()
    """the static obstacle map (buildings), [xmin, ymin, zmin, xmax, ymax, zmax]"""
    controller: ControllerParams = ControllerParams()
    avoid: bool = True
    """False: goal seeking only (comparison mode)"""
    idle_timeout_s: float = 900.0
    """exit if no observation arrives for this long after the first"""


class Agent:
    """The decision logic of one UAV, without transport (tests drive it directly)."""

    def __init__(self, cfg: AgentConfig) -> None:
        self.cfg = cfg
        self.rng = np.random.default_rng(derive_seed(cfg.seed, "uav", cfg.uav))
        self.boxes = np.asarray(cfg.boxes, dtype=float).reshape(-1, 6)
        self.table = NeighbourTable()
        self.malformed = 0

    def decide(self, obs: wire.Observation) -> wire.Action:
        """The decision for one observation. ``compute_ms`` is the CPU time of this thread
        for the decision (what an edge board would spend; on a loaded host the wall time
        also holds preemption, which the world's end-to-end latency shows)."""
        t0 = time.thread_time()
        pos, vel, goal = np.asarray(obs.pos), np.asarray(obs.vel), np.asarray(obs.goal)
        self.table.update(obs.radio)
        npos, nvel, _ = self.table.neighbours(obs.t, np.asarray(obs.sensed))
        vcmd, _ = choose_velocity(pos, vel, goal, npos, nvel, self.boxes, self.cfg.controller, self.cfg.avoid)
        report = wire.RadioReport(self.cfg.uav, obs.t, tuple(pos), tuple(vel))
        ms = (time.thread_time() - t0) * 1000.0
        return wire.Action(f"uav/{self.cfg.uav}", obs.tick, self.cfg.uav, tuple(vcmd), round(ms, 4), self.malformed, report)


def main(cfg: AgentConfig) -> int:
    """Process entry point (called in a fresh child forked from the preloaded server)."""
    die_with_parent()
    stop = install_stop_handlers()
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    import zenoh

    from hfgat.zconf import client_config

    keys = Keys(cfg.run)
    agent = Agent(cfg)
    inbox: queue.SimpleQueue = queue.SimpleQueue()
    with zenoh.open(client_config(list(cfg.connect))) as session:
        sub = session.declare_subscriber(keys.obs(cfg.uav), lambda s: inbox.put(s.payload.to_bytes()))
        pub = session.declare_publisher(keys.act(cfg.uav), congestion_control=zenoh.CongestionControl.BLOCK)
        token = session.liveliness().declare_token(keys.alive("uav", cfg.uav))
        last = None
        try:
            while not stop.is_set():
                try:
                    data = inbox.get(timeout=0.2)
                except queue.Empty:
                    if last is not None and time.monotonic() - last > cfg.idle_timeout_s:
                        print(f"uav {cfg.uav}: no observation for {cfg.idle_timeout_s:.0f} s; exiting", file=sys.stderr)
                        break
                    continue
                last = time.monotonic()
                try:
                    obs = wire.decode(data, wire.Observation)
                    if obs.uav != cfg.uav:
                        raise WireError(f"observation for UAV {obs.uav} on the key of UAV {cfg.uav}")
                except WireError:
                    agent.malformed += 1
                    continue
                pub.put(wire.encode(agent.decide(obs)))
        finally:
            token.undeclare()
            sub.undeclare()
            pub.undeclare()
    return 0
