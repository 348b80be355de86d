"""One UAV agent process: observation in, decision, action (+ broadcast) out, per tick."""

from __future__ import annotations

import math
import queue
import sys
import time
from dataclasses import dataclass

import numpy as np

from hfgat import wire
from hfgat.control import ControlKey
from hfgat.errors import WireError
from hfgat.membership import LedgerMembership
from hfgat.pki import load_identity, uav_cn
from hfgat.keys import Keys
from hfgat.regions import first_coordinator, region_of
from hfgat.proc import derive_seed, die_with_parent, inbox as new_inbox, install_stop_handlers

from . import DEFAULT_CHECKPOINT, STACKS  # noqa: F401 - re-exported
from .attacks import false_position
from .controller import ControllerParams, choose_velocity, goal_velocity
from .features import EXPERIENCE, POS_WEIGHT, TrackTable
from .orca import OrcaParams, orca_velocity
from .privacy import POSITION_EPSILON, privatize
from .shield import shield


DISCREPANCY_M = 25.0


def tick_plausible(tick: int, last_tick: int, elapsed_s: float, decision_hz: float) -> bool:
    """Could the world have reached ``tick`` ``elapsed_s`` after it sent ``last_tick``?
    In realtime it ticks at ``decision_hz``; in lockstep it waits for this UAV's answer
    (or a deadline of seconds) each tick. Twice the rate, plus two, covers both, so a
    forged far-future tick cannot make the UAV ignore the world's real ones."""
    return tick <= last_tick + 2 + math.ceil(2.0 * max(elapsed_s, 0.0) * decision_hz)


class TickFilter:
    """Which observation to answer: each tick once, never an older one, and none from
    further ahead than the world could be (``tick_plausible``). An older tick that comes
    a second time is the lockstep world re-sending what it still waits for: the tick this
    UAV answered last did not come from the world, and the world's is followed again."""

    def __init__(self, decision_hz: float, now: float) -> None:
        self.hz = decision_hz
        self.last_tick = -1
        self.last_at = now
        self.stale_seen: dict[int, int] = {}

    def verdict(self, tick: int, now: float) -> str:
        """"new" (decide), "repeat" (send the last answer again), "stale" (skip) or
        "refused" (drop and count)."""
        if tick == self.last_tick:
            return "repeat"
        if tick < self.last_tick:
            seen = self.stale_seen[tick] = self.stale_seen.get(tick, 0) + 1
            if len(self.stale_seen) > 64:
                del self.stale_seen[min(self.stale_seen)]
            if seen < 2:
                return "stale"
        elif not tick_plausible(tick, self.last_tick, now - self.last_at, self.hz):
            return "refused"
        self.last_tick, self.last_at = tick, now
        self.stale_seen.clear()
        return "new"


@dataclass(frozen=True, kw_only=True)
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
    stack: str = "hfgat"
    """hfgat (Algorithm 2), geometric (controller only), monolithic (dense attention over
    every UAV heard), orca (RVO2 via pyrvo, planar)"""
    n_uavs: int = 1
    """swarm size n (k = ceil(log2 n) regional neighbours)"""
    region_size: int = 30
    """UAVs per region; the coordinator of a region is its lowest live id"""
    privacy_epsilon: float = POSITION_EPSILON
    """layer-1 position privacy of broadcasts, per metre (0: off)"""
    checkpoint: str = ""
    """model checkpoint ("" : the one shipped in the package)"""
    decision_dt: float = 0.1
    """decision period, s"""
    fl: bool = False
    """take part in layer-2 federated learning (hfgat stack)"""
    dp: str = "adaptive"
    """DP of the updates: adaptive (eq. 5), static:<eps>, off"""
    privacy_budget: float = 0.0
    """total epsilon a UAV may spend on updates (0: no limit)"""
    attack: str = ""
    """this UAV is Byzantine with this attack ("" honest)"""
    byzantine_in_region: int = 0
    """Byzantine UAVs in this UAV's region (colluding attacks use it)"""
    region_members: int = 0
    """UAVs in this UAV's region"""
    idle_timeout_s: float = 900.0
    """exit if no observation arrives for this long after the first"""
    identity: str = ""
    """an enrolled identity's directory (hfgat enroll): mutual TLS on every link, and its key signs
    this UAV's critical events (instead of the key the run seed derives)"""
    control_pub: str = ""
    """the public key (hex) that signs the world's done: with it the UAV ends when the
    mission does (a UAV on its own host, ``hfgat uav``); without, its launcher stops it"""
    orca: OrcaParams = OrcaParams()
    """the ORCA stack's settings"""
    danger_weight: float | None = None
    """the learned cost's weight of the danger against the preference (None: the tuned
    ``agents.policy.W_SEP``; ``hfgat bench weight-sweep`` tries others)"""
    danger_gate_m: float | None = None
    """an experiment, off by default: count a pair's danger in a candidate's cost only below
    this predicted closest approach (``agents.policy.FastHead.gate_m``)"""
    shield: bool = False
    """the safety shield (``agents.shield``) checks every command of the avoiding stacks"""
    report: bool = False
    """with ``identity``: at the end, send its signed report to the world (``hfgat.report``)"""
    ledger: LedgerMembership = LedgerMembership()
    """the run's ledger (none by default): critical events go to peer uav mod its peers,
    and its ordered decisions (a region's new coordinator) take effect here"""
    altitude_cap_m: float = 400.0
    """geofence ceiling proven at critical events"""
    geofence_margin_m: float = 20.0
    """closer than this to the ceiling is a critical event"""
    speed_limit_m_s: float = 15.0
    """speed limit proven at critical events"""
    critical_min_interval_s: float = 2.0
    """at most one critical-event proof per this many seconds"""
    fl_pos_weight: float = POS_WEIGHT
    """weight of the positives in the federated head's loss (1: plain BCE)"""
    fl_experience: int = EXPERIENCE
    """0: local steps on the last 32 self-labelled windows; N: on 32 drawn from a
    reservoir of N windows sampled over the whole mission"""


class Agent:
    """The decision logic of one UAV, without transport (tests drive it directly)."""

    def __init__(self, cfg: AgentConfig, model=None) -> None:
        if cfg.stack not in STACKS:
            raise ValueError(f"stack must be one of {STACKS} (got {cfg.stack!r})")
        self.cfg = cfg
        self.rng = np.random.default_rng(derive_seed(cfg.seed, "uav", cfg.uav))
        self.boxes = np.asarray(cfg.boxes, dtype=float).reshape(-1, 6)
        self.tracks = TrackTable()
        self.malformed = 0
        self.policy = None
        if cfg.stack in ("hfgat", "monolithic") and cfg.avoid:
            if model is None:
                from .tgat import HFGATModel

                model, _ = HFGATModel.load(cfg.checkpoint or DEFAULT_CHECKPOINT)
            from .hierarchy import HierarchicalPolicy    # torch: only the learned stacks load it

            self.policy = HierarchicalPolicy(model, cfg.n_uavs, cfg.controller, self.boxes,
                                             dense_all=cfg.stack == "monolithic", w_sep=cfg.danger_weight,
                                             danger_gate_m=cfg.danger_gate_m)
        self.critical: tuple[str, float, float, float] | None = None
        """the critical event of the last decision, to prove after the action is sent"""
        self._last_critical = -math.inf
        self.region = region_of(cfg.uav, cfg.region_size)
        self.coordinators = (first_coordinator(self.region, cfg.region_size),)
        self.ordered = cfg.ledger.decision_stream(Keys(cfg.run).base)
        self.fed = None
        if cfg.fl and self.policy is not None:
            from .federated import FederatedClient

            self.fed = FederatedClient(self.policy.model, cfg.uav, self.region, cfg.region_members or cfg.region_size,
                                       np.random.default_rng(derive_seed(cfg.seed, "uav-fl", cfg.uav)), cfg.dp,
                                       cfg.privacy_budget or None, cfg.attack or None, cfg.byzantine_in_region,
                                       pos_weight=cfg.fl_pos_weight, experience=cfg.fl_experience)

    def on_ordered(self, raw: bytes) -> None:
        """A peer's copy of an ordered ledger decision; once f + 1 peers signed it (and the
        region's authority signed the decision), a new coordinator of this UAV's region
        takes effect (it becomes one of the sparse layer's neighbours)."""
        if self.ordered is None:
            return
        try:
            changes = self.ordered.coordinators(raw, time.monotonic())
        except WireError:
            self.malformed += 1
            return
        for _, region, uav in changes:
            if region == self.region:
                self.coordinators = (uav,)

    def perceive(self, obs: wire.Observation) -> None:
        """This tick's detections and radio reports into the track table, as rows
        [t, pos, vel, source]; a detection wins over a report of the same UAV."""
        me = self.cfg.uav
        sensed = np.asarray(obs.sensed).reshape(-1, wire.SENSED_WIDTH)
        sensed = sensed[sensed[:, 0] != me]
        radio = [r for r in obs.radio if r.sender != me]
        rows = np.concatenate([np.array([(r.t, *r.pos, *r.vel, 1.0) for r in radio]).reshape(-1, 8),
                               np.column_stack([np.full(len(sensed), obs.t), sensed[:, 1:7], np.zeros(len(sensed))])])
        at = {r.sender: i for i, r in enumerate(radio)}         # the last report of each sender
        det = {j: len(radio) + i for i, j in enumerate(sensed[:, 0].astype(np.int64).tolist())}
        if self.fed is not None:
            # cross-check: a report far from what our own sensor sees of that UAV is a lie
            # (beyond the privacy noise: P(|Laplace noise| > 25 m) < 1e-3 at epsilon 0.5)
            both = [j for j in at if j in det]
            if both:
                r, d = rows[[at[j] for j in both]], rows[[det[j] for j in both]]
                far = np.linalg.norm(r[:, 1:4] + r[:, 4:7] * (obs.t - r[:, 0:1]) - d[:, 1:4], axis=1) > DISCREPANCY_M
                self.fed.suspects.update(np.asarray(both)[far].tolist())
        at.update(det)
        self.tracks.update_rows(obs.t, np.asarray(obs.pos), np.asarray(obs.vel), list(at), rows[list(at.values())])

    def radio_report(self, t: float, pos: np.ndarray, vel: np.ndarray, npos: np.ndarray) -> wire.RadioReport:
        """What this UAV broadcasts with its decision at ``t``: its position under the
        privacy noise, or, for the false-position attack, a lie (``npos``: the neighbours
        it knows, one of which a ghost sits on). The DAgger rollouts send it too, so that
        training sees the same radio tracks as flight."""
        eps = self.cfg.privacy_epsilon or None
        shown = privatize(pos, self.rng, eps, self.cfg.controller.planar)
        if self.cfg.attack == "false-position":
            mode = ("offset", "jump", "ghost")[self.cfg.uav % 3]
            target = npos[np.argmin(np.linalg.norm(npos - pos, axis=1))] if len(npos) else None
            shown = false_position(pos, t, self.rng, mode, target)
        return wire.RadioReport(self.cfg.uav, t, tuple(shown.tolist()), tuple(vel.tolist()))

    def decide(self, obs: wire.Observation) -> wire.Action:
        """The decision for one observation. ``compute_ms`` is the CPU time of this thread
        for the decision (what an edge board would spend; on a loaded host the wall time
        also holds preemption, which the world's end-to-end latency shows)."""
        t0 = time.thread_time()
        pos, vel, goal = np.asarray(obs.pos), np.asarray(obs.vel), np.asarray(obs.goal)
        self.perceive(obs)
        ids, npos, nvel, _ = self.tracks.current(obs.t)     # the neighbours as known now, read once
        l1 = l2 = -1.0
        reflexive = False
        risks: tuple[float, ...] = ()
        rrisks: tuple[float, ...] = ()
        cp = self.cfg.controller
        if self.policy is not None:
            d = self.policy.decide(obs.t, pos, vel, goal, self.tracks, self.coordinators)
            vcmd, reflexive, l1 = d.vcmd, d.reflexive, d.l1_ms
            l2 = -1.0 if d.l2_ms is None else d.l2_ms
            risks = tuple(np.column_stack([d.local_ids, d.local_risk]).ravel().tolist())
            if len(d.regional_conflict):
                rrisks = tuple(np.column_stack([d.regional_ids, d.regional_conflict]).ravel().tolist())
            if self.fed is not None:
                exp = d.local_z if self.fed.pairs else d.local_feats
                self.fed.record(obs.t, d.local_ids, exp if exp is not None else np.zeros((0,)),
                                d.own, d.neighbour_ids, d.neighbour_dist)
        elif self.cfg.stack == "orca" and self.cfg.avoid:
            op = self.cfg.orca
            vcmd = orca_velocity(pos, vel, goal_velocity(pos, goal, self.boxes, cp), npos, nvel,
                                 cp.safety_radius / 2 + op.margin, cp.v_max, self.cfg.decision_dt, self.boxes,
                                 None if cp.planar else float(goal[2]), time_horizon=op.time_horizon)
        else:
            vcmd, _ = choose_velocity(pos, vel, goal, npos, nvel, self.boxes, cp, self.cfg.avoid)
        shielded = False
        if self.cfg.shield and self.cfg.avoid:
            vcmd, shielded = shield(np.asarray(vcmd, dtype=float), pos, vel, npos, nvel, self.boxes, cp)
        self.critical = None
        if self.cfg.ledger.enabled and obs.t - self._last_critical >= self.cfg.critical_min_interval_s:
            kind = "reflexive" if reflexive else (
                "geofence" if pos[2] > self.cfg.altitude_cap_m - self.cfg.geofence_margin_m else "")
            if kind:
                self._last_critical = obs.t
                self.critical = (kind, obs.t, float(pos[2]), float(np.linalg.norm(vel)))
        report = self.radio_report(obs.t, pos, vel, npos)
        ms = (time.thread_time() - t0) * 1000.0
        return wire.Action(f"uav/{self.cfg.uav}", obs.tick, self.cfg.uav, tuple(np.asarray(vcmd).tolist()), round(ms, 4),
                           self.malformed, report, round(l1, 4), round(l2, 4), bool(reflexive), risks, rrisks,
                           bool(shielded))


def _on_done(raw: bytes, control, stop, agent: Agent) -> None:
    """The world's signed done ends this UAV; anything else on the key is counted."""
    try:
        wire.decode(raw, wire.Done, verify=control)
        stop.set()
    except WireError:
        agent.malformed += 1
    except Exception:                   # a callback never raises into Zenoh
        agent.malformed += 1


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

    from hfgat.report import send_report
    from hfgat.zconf import client_config

    keys = Keys(cfg.run)
    agent = Agent(cfg)
    from hfgat.identity import uav_key

    from compliance.entry import NonCompliant, critical_event

    ident = load_identity(cfg.identity, cn=uav_cn(cfg.uav), run=cfg.run) if cfg.identity else None
    ukey = ident.signing_key() if ident is not None else uav_key(cfg.seed, cfg.uav)
    inbox: queue.Queue = new_inbox()
    with zenoh.open(client_config(list(cfg.connect), ident)) as session:
        sub = session.declare_subscriber(keys.obs(cfg.uav), lambda s: inbox.put(s.payload.to_bytes()))
        pub = session.declare_publisher(keys.act(cfg.uav), congestion_control=zenoh.CongestionControl.BLOCK)
        token = session.liveliness().declare_token(keys.alive("uav", cfg.uav))
        subs, grad_pub = [], None
        fl_inbox: queue.Queue = new_inbox()
        if agent.fed is not None:
            def _on_fl(sample, kind):
                # applied by the main loop between decisions (the model is not thread-safe)
                fl_inbox.put((kind, sample.payload.to_bytes()))

            subs = [session.declare_subscriber(keys.model(agent.region), lambda s: _on_fl(s, wire.ModelUpdate)),
                       session.declare_subscriber(keys.threat(agent.region), lambda s: _on_fl(s, wire.Threat))]
            grad_pub = session.declare_publisher(keys.grad(agent.region, cfg.uav),
                                                 congestion_control=zenoh.CongestionControl.BLOCK)
        ledger_inbox: queue.Queue = new_inbox()
        if agent.ordered is not None:
            # ordered decisions that concern this UAV: its region's coordinator
            subs.append(session.declare_subscriber(keys.ledger_ordered("*"),
                                                      lambda s: ledger_inbox.put(s.payload.to_bytes())))
        if cfg.control_pub:
            control = ControlKey(keys.base, cfg.control_pub)
            subs.append(session.declare_subscriber(keys.ctl_done, lambda s: _on_done(s.payload.to_bytes(), control,
                                                                                      stop, agent)))
        last = None
        last_action = None
        ticks = TickFilter(1.0 / cfg.decision_dt, time.monotonic())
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
                # a controller acts on the newest observation: under load, older ones still
                # queued are stale and are skipped (the world counts observations left
                # unanswered), never answered late one by one; each is validated, so a
                # malformed one queued last cannot hide the world's
                batch = [data]
                while True:
                    try:
                        batch.append(inbox.get_nowait())
                    except queue.Empty:
                        break
                while not ledger_inbox.empty():
                    agent.on_ordered(ledger_inbox.get())
                while not fl_inbox.empty():
                    kind, raw = fl_inbox.get()
                    try:
                        m = wire.decode(raw, kind)
                    except WireError:
                        agent.malformed += 1
                        continue
                    taken = (agent.fed.on_model if kind is wire.ModelUpdate else agent.fed.on_threat)(m)
                    agent.malformed += not taken
                obs, repeat = None, False
                for raw in batch:
                    try:
                        o = wire.decode(raw, wire.Observation)
                        o.check_member(cfg.uav, cfg.n_uavs)
                    except WireError:
                        agent.malformed += 1
                        continue
                    verdict = ticks.verdict(o.tick, time.monotonic())
                    if verdict == "refused":
                        agent.malformed += 1
                    elif verdict == "new":
                        obs, repeat = o, False
                    elif verdict == "repeat":
                        repeat = obs is None
                if obs is None:
                    # lockstep re-sent an observation already answered (the answer was lost or
                    # late): send that answer again rather than decide twice on one tick
                    if repeat and last_action is not None:
                        pub.put(last_action)
                    continue
                try:
                    last_action = wire.encode(agent.decide(obs))
                except Exception as exc:  # a valid observation this UAV cannot decide on is dropped, not fatal
                    agent.malformed += 1
                    print(f"uav {cfg.uav}: no decision on tick {obs.tick}: {type(exc).__name__}: {exc}", file=sys.stderr)
                    continue
                pub.put(last_action)
                if agent.critical is not None:
                    kind, t, alt, speed = agent.critical
                    try:
                        sub_msg = critical_event(ukey, cfg.uav, t, kind, alt, speed, cfg.altitude_cap_m,
                                                 cfg.speed_limit_m_s)
                        session.put(keys.ledger_store(cfg.uav % cfg.ledger.peers), sub_msg,
                                    congestion_control=zenoh.CongestionControl.BLOCK)
                    except NonCompliant as exc:
                        print(f"uav {cfg.uav}: no compliance proof at t={t:.1f}: {exc}", file=sys.stderr)
                if grad_pub is not None:
                    upd = agent.fed.maybe_update(obs.t)
                    if upd is not None:
                        grad_pub.put(wire.encode(upd))
        finally:
            if cfg.report and ident is not None:
                send_report(session, keys, uav_cn(cfg.uav), {"uav": cfg.uav, "stack": cfg.stack,
                                                             "shield": cfg.shield and cfg.avoid,
                                                             "malformed": agent.malformed}, ident.control_key())
            for s in subs:
                s.undeclare()
            if grad_pub is not None:
                grad_pub.undeclare()
            token.undeclare()
            sub.undeclare()
            pub.undeclare()
    return 0
