"""The world process: runs :class:`sim_world.world.World` on a clock, over Zenoh.

``lockstep``: tick t advances only when every live agent has answered t or the deadline
passed. ``realtime``: physics runs on the wall clock and applies whatever action has
arrived; late actions are late.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zenoh

from hfgat import wire
from hfgat.config import config_file_cli
from hfgat.control import ControlKey
from hfgat.errors import ConfigError, WireError
from hfgat.guard import CallbackErrors
from hfgat.keys import Keys
from hfgat.membership import LedgerMembership
from hfgat.pki import load_identity
from hfgat.metrics import (REGIONAL_HORIZON_S, REGIONAL_RADIUS_M, RISK_HORIZON_S, RISK_RADIUS_M, auc, precision_recall,
                           truth_labels)
from hfgat.proc import die_with_parent, install_stop_handlers
from hfgat.stats import percentiles

from .spec import from_plain
from .world import World


@dataclass(frozen=True)
class WorldConfig:
    run: str
    """run id (key-expression root)"""
    connect: tuple[str, ...]
    """Zenoh router endpoints"""
    spec: dict
    """the RunSpec as a plain dict"""
    out: str
    """directory for world results and the trajectory"""
    clock: str = "lockstep"
    """"lockstep" or "realtime\""""
    start_timeout_s: float = 600.0
    """give up if no start arrives within this"""
    ledger: LedgerMembership = LedgerMembership()
    """the run's ledger (none by default): its ordered decisions (a region's new
    coordinator) take effect here"""
    identity: str = ""
    """an enrolled identity's directory (hfgat enroll): mutual TLS on every link"""
    operator_pub: str = ""
    """the operator's public key (hex): its signed stop on ``ctl/stop`` (``hfgat stop``)
    ends the mission early, as a stop signal to the world would ("" : none is taken)"""
    self_start_s: float = 0.0
    """0: wait for the launcher's signed start. More: start without one (``hfgat world``,
    UAVs on other hosts), at tick 0 once every UAV's liveliness token is there, or after
    this many seconds with the UAVs that are"""
    control_key: str = ""
    """the run's control key (private, hex; hfgat.control): the world takes only a start
    signed with it and signs its progress and done ("": a world started by hand, which
    takes unsigned starts and signs nothing)"""


class Link:
    """The world's Zenoh side: actions in, observations out, liveliness of the UAVs."""

    def __init__(self, session, keys: Keys, world: World, ledger: LedgerMembership = LedgerMembership(),
                 control: ControlKey | None = None) -> None:
        self.s, self.k, self.world = session, keys, world
        self.control = control
        self.ordered = ledger.decision_stream(keys.base)
        self.cond = threading.Condition()
        self.pending: dict[int, wire.Action] = {}
        self.answered: set[int] = set()
        self.t_pub: dict[int, dict[int, float]] = {}
        """per UAV: tick -> when its observation was published (the last few ticks, so a
        late action is still measured, not left out of the latency)"""
        self.measured: dict[int, int] = {}
        self.late = 0
        self.stale_actions = 0
        """actions for an observation older than the last 64 sent to that UAV"""
        self.missed_deadlines = 0
        self.overruns = 0
        self.published = 0
        self.e2e_ms: list[float] = []
        self.compute_ms: list[float] = []
        self.l1_ms: list[float] = []
        self.l2_ms: list[float] = []
        self.l12_ms: list[float] = []
        self.reflexive = 0
        self.shielded = 0
        """answers whose command the UAV's safety shield replaced"""
        self.layered = 0
        self.pred: list[np.ndarray] = []
        self.rpred: list[np.ndarray] = []
        self.malformed = 0
        self.agent_malformed: dict[int, int] = {}
        self.msgs = np.zeros(world.n, dtype=np.int64)
        self.bytes = np.zeros(world.n, dtype=np.int64)
        self.live_tokens: set[int] = set()
        self.dead: set[int] = set()
        self.start: wire.Start | None = None
        self.phase_ms: dict[str, list[float]] = {"observe_publish": [], "wait_actions": [], "physics": []}
        # BLOCK: a burst of one observation per UAV must not be dropped by the tx queue
        self.pubs = {i: session.declare_publisher(keys.obs(i), congestion_control=zenoh.CongestionControl.BLOCK)
                     for i in range(world.n)}
        self.last_obs: dict[int, bytes] = {}
        self.pending_coord: list[tuple[int, int]] = []
        self.coord_seen: set[bytes] = set()
        self.coordinator_changes: list[dict] = []
        self.resent = 0
        self.errors = CallbackErrors("world")
        g = self.errors.guard
        self.subs = [
            session.declare_subscriber(keys.act_all, g("act", self._on_act)),
            session.declare_subscriber(keys.ctl_start, g("start", self._on_start)),
            session.liveliness().declare_subscriber(keys.alive("uav", "*"), g("alive", self._on_alive), history=True),
        ]
        if self.ordered is not None:
            # ordered ledger decisions that change the radio: a region's new coordinator
            self.subs.append(session.declare_subscriber(keys.ledger_ordered("*"), g("ordered", self._on_ordered)))

    def _on_act(self, sample) -> None:
        now = time.monotonic()
        data = sample.payload.to_bytes()
        try:
            uav = self.k.parse_uav(str(sample.key_expr), "act")
            a = wire.decode(data, wire.Action)
            a.check_member(uav, self.world.n)
        except WireError:
            with self.cond:
                self.malformed += 1
            return
        with self.cond:
            sent = self.t_pub.get(uav, {})
            t_sent = sent.get(a.tick)
            if t_sent is None and a.tick > max(sent, default=-1):
                self.malformed += 1  # it answers an observation never sent: a forgery
                return
            self.msgs[uav] += 1
            self.bytes[uav] += len(data)
            if t_sent is None:
                self.stale_actions += 1  # it answers one older than the window: too late to apply
                return
            self.agent_malformed[uav] = a.malformed
            prev = self.pending.get(uav)
            if prev is None or a.tick >= prev.tick:
                self.pending[uav] = a
            if a.tick == max(sent, default=-1):
                self.answered.add(uav)
            if a.tick > self.measured.get(uav, -1):
                self.measured[uav] = a.tick
                if a.tick != max(sent):
                    self.late += 1  # a newer observation had gone out before this answer came
                self.e2e_ms.append((now - t_sent) * 1000.0)
                self.compute_ms.append(a.compute_ms)
                self.shielded += a.shielded
                if a.l1_ms >= 0:
                    self.l1_ms.append(a.l1_ms)
                    self.reflexive += a.reflexive
                    self.layered += 1
                if a.l2_ms >= 0:
                    self.l2_ms.append(a.l2_ms)
                    self.l12_ms.append(a.l1_ms + a.l2_ms)
                if a.risks:
                    r = np.asarray(a.risks).reshape(-1, 2)
                    self.pred.append(np.column_stack([np.full(len(r), a.tick), np.full(len(r), uav), r]))
                if a.regional_risks:
                    r = np.asarray(a.regional_risks).reshape(-1, 2)
                    self.rpred.append(np.column_stack([np.full(len(r), a.tick), np.full(len(r), uav), r]))
                self.cond.notify_all()

    def _on_ordered(self, sample) -> None:
        """A peer's copy of an ordered decision; a new coordinator takes effect once f + 1
        peers signed it (applied by the run loop between ticks)."""
        with self.cond:
            try:
                changes = self.ordered.coordinators(sample.payload.to_bytes(), time.monotonic())
            except WireError:
                self.malformed += 1
                return
            for tx, region, uav in changes:
                if tx not in self.coord_seen:
                    self.coord_seen.add(tx)
                    self.pending_coord.append((region, uav))

    def _on_start(self, sample) -> None:
        try:
            msg = wire.decode(sample.payload.to_bytes(), wire.Start, verify=self.control)
            if self.start is not None or any(u >= self.world.n for u in msg.uavs):
                raise WireError("a second start, or one naming UAVs the run does not have")
        except WireError:
            with self.cond:
                self.malformed += 1
            return
        with self.cond:
            self.start = msg
            self.cond.notify_all()

    def _on_alive(self, sample) -> None:
        try:
            _, ident = self.k.parse_alive(str(sample.key_expr))
            if not ident.isdigit() or int(ident) >= self.world.n:
                raise WireError(f"liveliness token of UAV {ident!r:.20}: not one of the run's {self.world.n}")
            uav = int(ident)
        except WireError:
            with self.cond:
                self.malformed += 1
            return
        with self.cond:
            if sample.kind == zenoh.SampleKind.DELETE:
                self.live_tokens.discard(uav)
                self.dead.add(uav)
            else:
                self.live_tokens.add(uav)
            self.cond.notify_all()

    def publish_obs(self, slot: int | None = None, slots: int = 1) -> None:
        """Publish the observations of this tick (of one slot of UAVs in realtime)."""
        obs = self.world.observations(slot, slots)
        if slot is None or slot == 0:
            self.last_obs = {}
        for o in obs:
            data = wire.encode(o)
            with self.cond:
                self.answered.discard(o.uav)
                sent = self.t_pub.setdefault(o.uav, {})
                sent[o.tick] = time.monotonic()
                if len(sent) > 64:
                    del sent[min(sent)]
                self.published += 1
            self.pubs[o.uav].put(data)
            self.last_obs[o.uav] = data
            self.msgs[o.uav] += 1
            self.bytes[o.uav] += len(data)

    def resend(self, uavs: set[int]) -> None:
        """Lockstep: publish this tick's observation again to UAVs that have not answered."""
        for uav in uavs:
            data = self.last_obs.get(uav)
            if data is not None:
                self.pubs[uav].put(data)
                self.resent += 1

    def apply_pending(self) -> None:
        with self.cond:
            pending, self.pending = self.pending, {}
            dead = set(self.dead)
            coord, self.pending_coord = self.pending_coord, []
        for region, uav in coord:
            if self.world.set_coordinator(region, uav):
                self.coordinator_changes.append({"t": round(self.world.t, 3), "region": region, "uav": uav})
        for uav in dead:
            if self.world.alive[uav]:
                self.world.kill(uav)
        for a in pending.values():
            self.world.apply_action(a)

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        for p in self.pubs.values():
            p.undeclare()


def _progress(link: Link, keys: Keys, session, world: World) -> None:
    msg = wire.Progress("world", world.tick, round(world.t, 3), world.spec.duration, int(world.alive.sum()),
                        int(world.reached.sum()), int(world.monitor.collided.sum()))
    session.put(keys.ctl_progress, wire.encode(msg, link.control))


def run_lockstep(link: Link, world: World, stop: threading.Event, keys: Keys, session) -> str:
    deadline_s = world.wp.lockstep_deadline_s
    resend_s = deadline_s / 3
    last_progress = 0.0
    while not stop.is_set():
        reason = world.done()
        if reason:
            return reason
        t0 = time.perf_counter()
        link.publish_obs()
        t1 = time.perf_counter()
        expected = set(int(i) for i in np.nonzero(world.alive)[0])
        end = time.monotonic() + deadline_s
        resend_at = time.monotonic() + resend_s
        with link.cond:
            while not stop.is_set():
                waiting = expected - link.answered - link.dead
                if not waiting:
                    break
                now = time.monotonic()
                if now >= end:
                    link.missed_deadlines += len(waiting)
                    break
                if now >= resend_at:
                    link.cond.release()
                    try:
                        link.resend(waiting)
                    finally:
                        link.cond.acquire()
                    resend_at = now + resend_s
                link.cond.wait(min(end - now, resend_at - now, 0.2))
        t2 = time.perf_counter()
        link.apply_pending()
        world.advance_tick()
        t3 = time.perf_counter()
        link.phase_ms["observe_publish"].append((t1 - t0) * 1e3)
        link.phase_ms["wait_actions"].append((t2 - t1) * 1e3)
        link.phase_ms["physics"].append((t3 - t2) * 1e3)
        if time.monotonic() - last_progress > 0.5:
            last_progress = time.monotonic()
            _progress(link, keys, session, world)
    return "stopped"


REALTIME_PHASES_PER_STEP = 4
"""realtime: observation phases per physics step (the loop runs this much faster than
physics, so a decision period holds substeps * this many phases)"""


def run_realtime(link: Link, world: World, stop: threading.Event, keys: Keys, session) -> str:
    """Physics on the wall clock; every UAV is observed once per decision period, in its own
    phase (id mod phases), as unsynchronised onboard clocks would be: no burst of n
    decisions at one instant. Whatever action arrived by a physics step is applied."""
    sub = world.wp.substeps
    m = REALTIME_PHASES_PER_STEP
    phases = sub * m
    period = world.dt / m
    t0 = time.monotonic()
    last_progress = 0.0
    k = 0
    reason = None
    while not stop.is_set():
        reason = world.done()
        if reason:
            break
        link.publish_obs(k % phases, phases)
        k += 1
        if k % m == 0:
            link.apply_pending()
            world.transmit()
            world.physics_step()
            if world.step_count % sub == 0:
                world.end_tick()
        slack = t0 + k * period - time.monotonic()
        if slack > 0:
            stop.wait(slack)
        else:
            link.overruns += 1
        if time.monotonic() - last_progress > 0.5:
            last_progress = time.monotonic()
            _progress(link, keys, session, world)
    return reason or "stopped"


def main(cfg: WorldConfig) -> int:
    from hfgat.zconf import client_config

    die_with_parent()
    stop = install_stop_handlers()
    spec = from_plain(cfg.spec)
    world = World(spec)
    keys = Keys(cfg.run)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    ident = load_identity(cfg.identity, cn="world", run=cfg.run) if cfg.identity else None
    with zenoh.open(client_config(list(cfg.connect), ident)) as session:
        control = ControlKey.from_private(keys.base, cfg.control_key) if cfg.control_key else None
        link = Link(session, keys, world, cfg.ledger, control)
        token = session.liveliness().declare_token(keys.alive("world", 0))
        if cfg.operator_pub:
            operator = ControlKey(keys.base, cfg.operator_pub)
            link.subs.append(session.declare_subscriber(keys.ctl_stop, link.errors.guard(
                "stop", lambda s: _on_stop(s.payload.to_bytes(), operator, link, stop))))
        try:
            if cfg.self_start_s > 0:
                _self_start(link, world, stop, cfg.self_start_s)
            give_up = time.monotonic() + cfg.start_timeout_s
            with link.cond:
                while link.start is None and not stop.is_set() and time.monotonic() < give_up:
                    link.cond.wait(0.2)
            if link.start is None:
                print("world: no start message arrived; exiting", file=sys.stderr)
                return 1
            for uav in range(world.n):
                if uav not in link.start.uavs:
                    world.kill(uav)
            wall0, cpu0 = time.monotonic(), time.process_time()
            runner = run_lockstep if cfg.clock == "lockstep" else run_realtime
            reason = runner(link, world, stop, keys, session)
            wall = time.monotonic() - wall0
            _progress(link, keys, session, world)
            path = out / "world_results.json"
            res = collect(link, world, cfg, reason, wall)
            res["world_cpu_s"] = round(time.process_time() - cpu0, 3)
            path.write_text(json.dumps(res, indent=1))
            np.savez_compressed(out / "trajectory.npz", positions=np.asarray(world.trajectory, dtype=np.float64),
                                goals=world.sc.goals, starts=world.sc.starts, boxes=world.sc.boxes,
                                dt_decision=1.0 / world.wp.decision_hz)
            session.put(keys.ctl_done, wire.encode(wire.Done("world", reason, str(path)), control),
                        congestion_control=zenoh.CongestionControl.BLOCK)
            time.sleep(0.05)
        finally:
            token.undeclare()
            link.close()
    return 0


def _on_stop(raw: bytes, operator: ControlKey, link: Link, stop) -> None:
    """The operator's signed stop ends the mission (its results are written as on a stop
    signal); anything else on the key is counted."""
    try:
        wire.decode(raw, wire.Done, verify=operator)
    except WireError:
        with link.cond:
            link.malformed += 1
        return
    print("world: the operator stopped the mission", file=sys.stderr, flush=True)
    stop.set()


def _self_start(link: Link, world: World, stop, wait_s: float) -> None:
    """Start with the UAVs whose tokens are live once all are, or after ``wait_s``."""
    give_up, said = time.monotonic() + wait_s, -1
    with link.cond:
        while not stop.is_set() and len(link.live_tokens) < world.n and time.monotonic() < give_up:
            if len(link.live_tokens) != said:
                said = len(link.live_tokens)
                print(f"world: {said} of {world.n} UAVs live; waiting up to {give_up - time.monotonic():.0f} s",
                      file=sys.stderr, flush=True)
            link.cond.wait(0.5)
        if link.live_tokens and link.start is None:
            link.start = wire.Start("world", tuple(sorted(link.live_tokens)))
            print(f"world: starting with {len(link.live_tokens)} of {world.n} UAVs", file=sys.stderr, flush=True)


def collect(link: Link, world: World, cfg: WorldConfig, reason: str, wall: float) -> dict:
    sim = max(world.t, 1e-9)
    n = world.n
    res = world.summary()
    res.update({
        "end_reason": reason,
        "clock": cfg.clock,
        "wall_s": round(wall, 3),
        "wall_s_per_sim_s": round(wall / sim, 4),
        "decision_latency_ms": {"agent_compute": percentiles(link.compute_ms), "end_to_end": percentiles(link.e2e_ms),
                                "layer1": percentiles(link.l1_ms), "layer2": percentiles(link.l2_ms),
                                "layers_1_and_2": percentiles(link.l12_ms)},
        "reflexive_share": round(link.reflexive / link.layered, 6) if link.layered else None,
        "shield_interventions": {"decisions": link.shielded, "share": round(link.shielded / max(len(link.e2e_ms), 1), 6),
                                 "basis": "answered decisions whose command the UAV's safety shield replaced"},
        "risk_accuracy": risk_accuracy(link, world),
        "regional_risk_accuracy": risk_accuracy(link, world, regional=True),
        "messages_per_uav_per_s": round(float(link.msgs.sum()) / n / sim, 3),
        "bytes_per_uav_per_s": round(float(link.bytes.sum()) / n / sim, 1),
        "rates_basis": "per simulated second; counts every message to and from each UAV process",
        "malformed_messages": {"world": link.malformed, "agents": int(sum(link.agent_malformed.values())),
                               "total": link.malformed + int(sum(link.agent_malformed.values()))},
        "callback_errors": dict(link.errors.counts),
        "missed_deadlines": link.missed_deadlines,
        "stale_actions": link.stale_actions,
        "observations_resent": link.resent,
        "coordinator_changes": link.coordinator_changes,
        "ordered_copies": link.ordered.counts if link.ordered else None,
        "observations_published": link.published,
        "observations_answered": len(link.e2e_ms),
        "late_actions": link.late,
        "late_actions_basis": "answers that reached the world after the UAV's next observation had been published "
                              "(realtime: a missed decision period); they are in end_to_end",
        "world_tick_phases_ms": {k: percentiles(v) for k, v in link.phase_ms.items()},
        "realtime_overruns": link.overruns,
        "realtime_overruns_basis": f"world loop iterations ({REALTIME_PHASES_PER_STEP} per physics step) that started late",
    })
    uavs = world.uav_results()
    for u in uavs:
        u["messages"] = int(link.msgs[u["id"]])
        u["bytes"] = int(link.bytes[u["id"]])
    res["uavs"] = uavs
    return res


def risk_accuracy(link: Link, world: World, regional: bool = False) -> dict | None:
    """Risk predictions of the agents against the world's ground truth: layer 1, did that
    neighbour come within RISK_RADIUS_M within RISK_HORIZON_S of the prediction? layer 2
    (``regional``), within REGIONAL_RADIUS_M within REGIONAL_HORIZON_S?"""
    preds = link.rpred if regional else link.pred
    if not preds:
        return None
    radius, horizon = (REGIONAL_RADIUS_M, REGIONAL_HORIZON_S) if regional else (RISK_RADIUS_M, RISK_HORIZON_S)
    p = np.concatenate(preds)
    traj = np.asarray(world.trajectory)
    k, i, j = p[:, 0].astype(int), p[:, 1].astype(int), p[:, 2].astype(int)
    ok = (j >= 0) & (j < world.n) & (k < len(traj))
    k, i, j, s = k[ok], i[ok], j[ok], p[ok, 3]
    labels = truth_labels(traj, k, i, j, int(round(horizon * world.wp.decision_hz)), radius)
    pr = precision_recall(labels, s, 0.8)
    a = auc(labels, s)
    window = int(10 * world.wp.decision_hz)
    over_time = []
    for w0 in range(0, int(k.max()) + 1 if len(k) else 0, window):
        m = (k >= w0) & (k < w0 + window)
        if m.sum():
            ba = precision_recall(labels[m], s[m], 0.8)["balanced_accuracy"]
            over_time.append({"t": round(w0 / world.wp.decision_hz, 1), "auc": auc(labels[m], s[m]),
                              "balanced_accuracy": None if ba is None else round(ba, 4)})
    return {"auc": a, "predictions": int(len(labels)), "positives": int(labels.sum()), "over_time": over_time,
            "note": None if a is not None else "AUC undefined: no neighbour came that close (no positive label)",
            "label": f"neighbour within {radius} m within {horizon} s (ground truth)", **pr}


def validate_config(cfg: WorldConfig) -> None:
    if cfg.clock not in ("lockstep", "realtime"):
        raise ConfigError(f"clock: expected lockstep or realtime (got {cfg.clock!r})")
    cfg.ledger.check()
    if cfg.control_key:
        ControlKey.from_private("check", cfg.control_key)
    if cfg.identity:
        load_identity(cfg.identity, cn="world", run=cfg.run)


def cli(argv: list[str] | None = None) -> int:
    cfg = config_file_cli("sim_world", "HF-GAT world process", WorldConfig, argv, validate_config)
    return cfg if isinstance(cfg, int) else main(cfg)
