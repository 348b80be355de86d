"""The world's simulation core, with no transport: ground truth, sensing, radio,
collisions and mission metrics. The process loop (``sim_world.process``) moves
messages in and out of it; tests drive it directly."""

from __future__ import annotations

import math

import numpy as np

from hfgat.regions import first_coordinator, region_of
from hfgat.wire import Action, Observation, RadioReport

from . import dynamics
from .collisions import CollisionMonitor
from .radio import Channel
from .sensing import sense
from .spec import RunSpec


class World:
    def __init__(self, spec: RunSpec, src: str = "world") -> None:
        self.spec = spec
        self.src = src
        self.sc = spec.build()
        n = self.n = self.sc.n
        self.wp = spec.world
        self.dt = 1.0 / self.wp.physics_hz
        seeds = np.random.SeedSequence([spec.seed, 0x3D]).spawn(3)
        self.sensor_rng, radio_rng, wind_rng = (np.random.default_rng(s) for s in seeds)
        self.pos = self.sc.starts.astype(float).copy()
        self.vel = np.zeros((n, 3))
        self.cmd = np.zeros((n, 3))
        self.alive = np.ones(n, dtype=bool)
        self.reached = np.zeros(n, dtype=bool)
        self.t_goal = np.full(n, np.nan)
        self.path_len = np.zeros(n)
        self.decisions = np.zeros(n, dtype=int)
        self.last_tick = np.full(n, -1)
        self.monitor = CollisionMonitor(n, self.wp.uav_radius, self.wp.collision_tolerance, self.sc.boxes)
        self.gusts = dynamics.Gusts(n, spec.wind, wind_rng)
        self.channel = Channel(spec.radio, spec.faults, radio_rng)
        self._outbox: dict[int, RadioReport] = {}
        self._inbox: dict[int, list[RadioReport]] = {}
        self.coordinators: dict[int, int] = {}
        self._coord_links = self.coordinator_links()
        self.step_count = 0
        self.tick = 0
        self.trajectory: list[np.ndarray] = [self.pos.copy()]

    @property
    def t(self) -> float:
        return self.step_count * self.dt

    # ------------------------------------------------------------ agents' side
    def observations(self, slot: int | None = None, slots: int = 1) -> list[Observation]:
        """This tick's observation for every live UAV (``slot``: only UAVs with
        ``id % slots == slot``), with the radio messages due for them."""
        for recv, msgs in self.channel.deliver(self.t).items():
            self._inbox.setdefault(recv, []).extend(msgs)
        mask = self.alive.copy()
        if slot is not None:
            mask &= (np.arange(self.n) % slots) == slot
        idx = np.nonzero(mask)[0]
        own_p, own_v, det = sense(self.pos, self.vel, idx, np.ones(self.n, dtype=bool), self.spec.sensors, self.sensor_rng)
        t = round(self.t, 6)
        own_p, own_v, goals = own_p.tolist(), own_v.tolist(), self.sc.goals[idx].tolist()
        return [Observation(self.src, self.tick, t, i, tuple(own_p[k]), tuple(own_v[k]), tuple(goals[k]),
                            tuple(det[k].ravel().tolist()), tuple(self._inbox.pop(i, ())))
                for k, i in enumerate(idx.tolist())]

    def apply_action(self, a: Action) -> bool:
        """Take a UAV's action; False (ignored) if it is older than one already applied."""
        i = a.uav
        if not (0 <= i < self.n) or not self.alive[i] or a.tick < self.last_tick[i]:
            return False
        self.last_tick[i] = a.tick
        self.cmd[i] = a.vcmd
        self.decisions[i] += 1
        if a.report is not None:
            self._outbox[i] = a.report
        return True

    def kill(self, uav: int) -> None:
        """The UAV's process is gone: it holds position (failsafe hover) and stays an obstacle."""
        if 0 <= uav < self.n:
            self.alive[uav] = False
            self.cmd[uav] = 0.0

    # ------------------------------------------------------------ time
    def coordinator_links(self) -> np.ndarray:
        """[receiver, coordinator] for every UAV: a region's coordinator is its first id
        until the ledger orders another (``set_coordinator``)."""
        rs = self.wp.region_size
        rec = np.arange(self.n)
        coord = np.array([self.coordinators.get(region_of(r, rs), first_coordinator(region_of(r, rs), rs)) for r in rec],
                         dtype=int)
        return np.column_stack([rec, coord])

    def set_coordinator(self, region: int, uav: int) -> bool:
        """An ordered decision: ``uav`` now coordinates ``region`` (its long-range link)."""
        rs = self.wp.region_size
        if not (0 <= uav < self.n and region_of(uav, rs) == region):
            return False
        self.coordinators[region] = uav
        self._coord_links = self.coordinator_links()
        return True

    def transmit(self) -> None:
        if self._outbox:
            senders = np.fromiter(self._outbox.keys(), dtype=int)
            self.channel.transmit(self.t, senders, self.pos, list(self._outbox.values()), self.alive,
                                  self._coord_links)
            self._outbox = {}

    def physics_step(self) -> None:
        p0 = self.pos
        air = np.linalg.norm(self.vel - np.asarray(self.spec.wind.mean), axis=1)
        wind = self.gusts.sample(air, self.dt)
        self.pos, self.vel = dynamics.step(p0, self.vel, self.cmd, wind, np.asarray(self.spec.wind.mean),
                                           self.spec.dynamics, self.dt)
        self.step_count += 1
        self.monitor.check(p0, self.pos, self.t)
        moving = ~self.reached
        self.path_len[moving] += np.linalg.norm(self.pos - p0, axis=1)[moving]
        at_goal = (np.linalg.norm(self.pos - self.sc.goals, axis=1) < self.wp.goal_radius) & ~self.reached
        if at_goal.any():
            self.reached |= at_goal
            self.t_goal[at_goal] = self.t

    def advance_tick(self) -> None:
        """Lockstep: broadcast this tick's reports, then physics up to the next tick."""
        self.transmit()
        for _ in range(self.wp.substeps):
            self.physics_step()
        self.end_tick()

    def end_tick(self) -> None:
        self.tick += 1
        self.trajectory.append(self.pos.copy())

    def done(self) -> str | None:
        if self.t >= self.spec.duration - 1e-9:
            return "duration"
        if self.wp.stop_when_done and np.all(self.reached | self.monitor.collided | ~self.alive):
            return "all-done"
        return None

    # ------------------------------------------------------------ metrics
    def uav_results(self) -> list[dict]:
        straight = np.linalg.norm(self.sc.goals - self.sc.starts, axis=1)
        m = self.monitor
        out = []
        for i in range(self.n):
            ms = float(m.min_sep[i])
            out.append({
                "id": i,
                "collided": bool(m.collided[i]),
                "reached_goal": bool(self.reached[i]),
                "success": bool(self.reached[i] and not m.collided[i]),
                "min_separation_m": round(ms, 4) if math.isfinite(ms) else None,
                "min_obstacle_clearance_m": round(float(m.min_obstacle[i]), 4) if math.isfinite(m.min_obstacle[i]) else None,
                "overlap_depth_m": round(float(m.overlap[i]), 4),
                "first_collision_s": None if math.isnan(m.first_t[i]) else round(float(m.first_t[i]), 3),
                "time_to_goal_s": None if math.isnan(self.t_goal[i]) else round(float(self.t_goal[i]), 3),
                "path_length_ratio": round(float(self.path_len[i] / straight[i]), 4) if straight[i] > 0 else None,
                "process_alive_at_end": bool(self.alive[i]),
                "decisions": int(self.decisions[i]),
            })
        return out

    def summary(self) -> dict:
        m = self.monitor
        n = self.n
        return {
            "collision_rate": round(float(m.collided.mean()), 6),
            "success_rate": round(float((self.reached & ~m.collided).mean()), 6),
            "reached_rate": round(float(self.reached.mean()), 6),
            "collision": {"uav_radius_m": self.wp.uav_radius, "collision_distance_m": m.collision_distance,
                          "tolerance_m": m.tolerance,
                          "rule": "UAV-UAV: closest distance over a physics step < collision_distance - tolerance; "
                                  "UAV-obstacle/ground: < uav_radius - tolerance",
                          "events": m.events[:200], "n_events": len(m.events),
                          "max_overlap_depth_m": round(float(m.overlap.max()) if n else 0.0, 4)},
            "radio": {"offered": self.channel.sent, "lost": self.channel.lost, "delivered": self.channel.delivered,
                      "loss_rate": round(self.channel.lost / self.channel.sent, 6) if self.channel.sent else None},
            "sim_time_s": round(self.t, 4),
            "ticks": self.tick,
        }
