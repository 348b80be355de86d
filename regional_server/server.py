"""The regional server process: Algorithm 1 over Zenoh, the threat score, failover, and
(region 0) the global merge.

Each region runs an active server (index 0) and a standby (index 1). Both receive every
update of the region and run the same deterministic Algorithm 1 on it, so the standby's
state mirrors the active's; only the leader (the lowest index whose liveliness token is
alive) publishes the model and the threat score. When the active server dies its token
disappears (a SIGKILL is seen through the router in milliseconds) and the standby starts
publishing at once: the UAVs need not do anything to fail over.

The leader of region 0 also merges the regions' latest models into a global model by a
coordinate-wise median every ``global_period_s`` and publishes it; every regional server
adopts a new global model as its next version.
"""

from __future__ import annotations

import hashlib
import json
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zenoh

from hfgat import wire
from hfgat.config import config_file_cli
from hfgat.control import ControlKey
from hfgat.errors import ConfigError, WireError
from hfgat.guard import CallbackErrors
from hfgat.decisions import region_uav, sign_decision, submit, submit_peers
from hfgat.identity import load_key, public_bytes, region_key
from hfgat.keys import Keys
from hfgat.membership import LedgerMembership
from hfgat.pki import load_identity, region_cn
from hfgat.proc import die_with_parent, install_stop_handlers

from fedmath.aggregate import AGGREGATIONS, SERVER_LR, sequence_loss, threat_score, trust_radius_for
from .algorithm1 import RegionalAggregator
from fedmath.privacy import ReleasePolicy, parse_dp, release_sigma

GLOBAL_REGION = -1
POLICY_REFUSED = "release epsilon"
"""rejected_why kind of updates whose release epsilon the region's privacy mode did not allow"""


RESUBMIT_S = 2.0
SEQ_WINDOW = 10
"""release numbers kept per UAV for the communication anomaly"""


@dataclass(frozen=True)
class ServerConfig:
    run: str
    """run id"""
    connect: tuple[str, ...]
    """Zenoh router endpoints"""
    region: int
    """region id"""
    index: int
    """0 active, 1 standby, ..."""
    members: tuple[int, ...]
    """UAV ids of the region"""
    theta0: tuple[float, ...]
    """initial parameters of the federated part"""
    out: str
    """directory for this server's results"""
    aggregation: str = "trimmed-mean"
    """trimmed-mean or fedavg"""
    dp: str = "adaptive"
    """the region's privacy mode (adaptive, static:<eps>, off): which release epsilons
    its UAVs' updates may declare"""
    trust_radius: float | None = None
    """the trust region around theta0 (``RegionalAggregator.trust_radius``; 0: none; None:
    the aggregation's default, ``fedmath.aggregate.trust_radius_for``)"""
    eta: float = SERVER_LR
    """server learning rate (hfgat bench privacy: at 0.02 neither learning nor DP noise
    moves the head within a mission)"""
    threat_period_s: float = 1.0
    """how often the threat score is published"""
    global_period_s: float = 10.0
    """region 0: how often the global model is merged"""
    regions: int = 1
    """number of regions (region 0 merges them)"""
    ledger: LedgerMembership = LedgerMembership()
    """the run's ledger (none by default): the leader submits quarantine, checkpoint and
    coordinator decisions to its peers, and they take effect here once ordered"""
    seed: int = 0
    """run seed: this region's authority key is derived from it (local runs)"""
    authority_key_file: str = ""
    """instead, this region's authority key from a file (PEM or 32 raw bytes)"""
    exit_at_done: bool = False
    """end when the world's signed done arrives (a server on its own host, ``hfgat
    region``); otherwise its launcher stops it"""
    identity: str = ""
    """an enrolled identity's directory (hfgat enroll): mutual TLS on every link"""
    report: bool = False
    """with ``identity``: at the end, send its results as its signed report to the world"""
    control_pub: str = ""
    """the run's control key (public, hex; hfgat.control): only a ctl/done signed with it
    ends the mission here ("": none, a server started by hand)"""
    servers_per_region: int = 2
    """server indices of a region are 0 .. this - 1 (liveliness tokens of others are ignored)"""
    quarantine_after: int = 5
    """rejections as anomalous (or persistently biased, or malformed) after which a UAV is
    quarantined: proposed to the ledger, or at once in a run without ledger peers. 5: an
    honest UAV is wrongly rejected 1-3 % of the time, so over a mission of 20 updates it
    reaches 3 with probability ~1 % (a third of the runs of 35 honest UAVs would lose one)
    and 5 with ~3e-5"""


class RegionalServer:
    def __init__(self, cfg: ServerConfig, session, keys: Keys) -> None:
        self.cfg, self.s, self.k = cfg, session, keys
        self.name = f"region{cfg.region}.{cfg.index}"
        self.lock = threading.Lock()
        self.trust_radius = trust_radius_for(cfg.aggregation, cfg.trust_radius)
        theta = np.asarray(cfg.theta0, dtype=np.float64)
        self.agg = RegionalAggregator(theta, region_size=max(len(cfg.members), 1), eta=cfg.eta,
                                      aggregation=cfg.aggregation, trust_radius=self.trust_radius)
        self.members = set(cfg.members)
        self.policy = ReleasePolicy(cfg.dp)
        self.verdicts: deque = deque(maxlen=200)
        self.seqs: dict[int, deque] = {}
        """per UAV, the release numbers of its last SEQ_WINDOW updates received"""
        self.discrepancy_msgs: deque = deque(maxlen=200)
        self.epsilon: dict[int, float] = {}
        self.malformed = 0
        self.live_servers: set[int] = set()
        self.regional_models: dict[int, np.ndarray] = {}
        self.global_version = 0
        self.threat_log: list[dict] = []
        self.model_log: list[dict] = []
        self.published = 0
        self.proposed: list[int] = []
        self.leader_since: float | None = None
        self.t0 = time.monotonic()
        self.pub_model = session.declare_publisher(keys.model(cfg.region), congestion_control=zenoh.CongestionControl.BLOCK)
        self.pub_threat = session.declare_publisher(keys.threat(cfg.region))
        self.errors = CallbackErrors(self.name)
        g = self.errors.guard
        self.subs = [
            session.declare_subscriber(keys.grad_all(cfg.region), g("grad", self._on_grad)),
            session.liveliness().declare_subscriber(keys.alive("region", "*"), g("alive", self._on_alive), history=True),
            session.declare_subscriber(keys.model(GLOBAL_REGION), g("global", self._on_global)),
            # the threat scores the UAVs hear (whichever server leads): the epsilons they may use
            session.declare_subscriber(keys.threat(cfg.region), g("threat", self._on_threat)),
        ]
        self.mission_over = threading.Event()
        self.coordinator = min(self.members) if self.members else 0
        self.live_uavs: set[int] = set()
        self.coordinator_changes: list[int] = []
        self.ordered = cfg.ledger.decision_stream(keys.base)
        self.authority = _authority(cfg)
        self.control = ControlKey(keys.base, cfg.control_pub) if cfg.control_pub else None
        if cfg.ledger.enabled:
            # a critical decision takes effect when the ledger orders it: once f + 1 of its
            # peers signed it at the same place of the order
            self.subs.append(session.declare_subscriber(keys.ledger_ordered("*"), g("ordered", self._on_ordered)))
            # the region's coordinator: when its process goes, propose the next live member
            self.subs.append(session.liveliness().declare_subscriber(keys.alive("uav", "*"),
                                                                     g("uav_alive", self._on_uav_alive), history=True))
        if cfg.ledger.enabled or cfg.exit_at_done:
            # once the mission is over the UAV processes are stopped: that is no failure
            # (and a server on its own host ends)
            self.subs.append(session.declare_subscriber(keys.ctl_done, g("done", self._on_done)))
        self.ordered_seen: set[bytes] = set()
        self.unordered: dict[bytes, float] = {}
        """decisions submitted and not yet seen ordered: submitted again every 2 s (the
        ledger orders a decision once however often it comes)"""
        self.resubmitted = 0
        self.checkpoints: dict[int, str] = {}
        self.adopted: list[str] = []
        """model checkpoints (by hash) the ledger ordered"""
        self.quarantine_effective: list[int] = []
        if cfg.region == 0 and cfg.regions > 1:
            self.subs.append(session.declare_subscriber(keys.model_all, g("regional_model", self._on_regional_model)))

    # ------------------------------------------------------------ inputs
    def _on_grad(self, sample) -> None:
        try:
            uav = self.k.parse_grad(str(sample.key_expr), self.cfg.region)
            g = wire.decode(sample.payload.to_bytes(), wire.GradUpdate)
            if g.uav != uav or g.region != self.cfg.region or uav not in self.members:
                raise WireError(f"update of UAV {g.uav} for region {g.region} on the key of UAV {uav}")
        except WireError:
            with self.lock:
                self.malformed += 1
            return
        with self.lock:
            before = self.agg.version
            suspicious_before = self.agg.suspicious.get(uav, 0)
            why = self.policy.check(g.release_epsilon)
            if why is None:
                v = self.agg.submit(uav, g.base_version, g.delta, release_sigma(g.release_epsilon))
            else:
                v = self.agg.reject(uav, why, kind=POLICY_REFUSED)
            found = suspicious_before < self.cfg.quarantine_after <= self.agg.suspicious.get(uav, 0)
            propose = self.cfg.ledger.enabled and found
            if found and not self.cfg.ledger.enabled:
                # no ledger to order the decision: it takes effect here at once (both
                # servers of the region see the same updates and decide alike)
                self._quarantine(uav)
            self.verdicts.append(v.accepted or v.reason.startswith("waiting"))
            if g.seq > 0:
                self.seqs.setdefault(uav, deque(maxlen=SEQ_WINDOW)).append(g.seq)
            self.discrepancy_msgs.append(bool(g.discrepancies))
            self.epsilon[uav] = g.epsilon
            changed = self.agg.version != before
        if changed:
            self._publish_model()
        if propose and self.leader:
            # a critical decision for layer 3: it takes effect once the ledger orders it
            with self.lock:
                self.proposed.append(uav)
            self._propose(f"quarantine uav={uav} region={self.cfg.region} by={self.name}".encode(), uav)

    def _on_threat(self, sample) -> None:
        try:
            th = wire.decode(sample.payload.to_bytes(), wire.Threat)
            if th.region != self.cfg.region:
                raise WireError(f"threat of region {th.region} on region {self.cfg.region}'s key")
        except WireError:
            with self.lock:
                self.malformed += 1
            return
        with self.lock:
            self.policy.hear(th.theta)

    def _quarantine(self, uav: int) -> None:
        """From now on this server refuses the UAV's updates (call with the lock held)."""
        if uav not in self.agg.quarantined:
            self.agg.quarantine(uav)
            self.quarantine_effective.append(uav)

    def _propose(self, text: bytes, peer: int = 0) -> None:
        """A decision of this region, signed with its authority key, to the ledger."""
        self._submit(sign_decision(self.authority, self.k.base, text), peer)

    def _submit(self, tx: bytes, peer: int = 0) -> None:
        """A critical decision to the ledger (through SUBMIT_COPIES peers from ``peer``
        on); it takes effect when ordered, and is submitted again until it is seen ordered."""
        submit(self.s, self.k, tx, submit_peers(peer, self.cfg.ledger.peers))
        with self.lock:
            self.unordered[tx] = time.monotonic()

    def _on_ordered(self, sample) -> None:
        """A peer's copy of an ordered decision: once f + 1 peers signed it, the decision
        takes effect here (in the order's order)."""
        with self.lock:
            try:
                txs = self.ordered.offer(sample.payload.to_bytes(), time.monotonic())
            except WireError:
                self.malformed += 1
                return
            before = self.agg.version
            for tx, text in txs:
                try:
                    coord = region_uav(text, "coordinator")
                    quarantine = region_uav(text, "quarantine")
                except WireError:
                    self.malformed += 1
                    continue
                self.unordered.pop(tx, None)
                if tx in self.ordered_seen:
                    continue
                self.ordered_seen.add(tx)
                if coord is not None and coord[0] == self.cfg.region:
                    self.coordinator = coord[1]
                    self.coordinator_changes.append(coord[1])
                elif text.startswith(b"adopt model "):
                    self.adopted.append(text.decode(errors="replace"))
                elif quarantine is not None and quarantine[0] == self.cfg.region:
                    self._quarantine(quarantine[1])
            changed = self.agg.version != before
        if changed:
            self._publish_model()    # the quarantine let the buffer aggregate

    def _on_done(self, sample) -> None:
        try:
            wire.decode(sample.payload.to_bytes(), wire.Done, verify=self.control)
        except WireError:
            with self.lock:
                self.malformed += 1
            return
        self.mission_over.set()

    def _on_alive(self, sample) -> None:
        try:
            _, ident = self.k.parse_alive(str(sample.key_expr))
            parts = ident.split(".")
            if len(parts) != 2 or not all(p.isdigit() for p in parts) or int(parts[1]) >= self.cfg.servers_per_region:
                raise WireError(f"liveliness token of server {ident!r:.20}: not <region>.<0..{self.cfg.servers_per_region - 1}>")
            region, idx = int(parts[0]), int(parts[1])
        except WireError:
            with self.lock:
                self.malformed += 1
            return
        if region != self.cfg.region:
            return
        with self.lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                self.live_servers.discard(idx)
            else:
                self.live_servers.add(idx)

    def _on_uav_alive(self, sample) -> None:
        try:
            _, ident = self.k.parse_alive(str(sample.key_expr))
            if not ident.isdigit() or len(ident) > 9:
                raise WireError(f"liveliness token of UAV {ident!r:.20}: not a UAV id")
            uav = int(ident)
        except WireError:
            with self.lock:
                self.malformed += 1
            return
        if uav not in self.members:
            return   # another region's UAV (every server hears every UAV's token)
        propose = None
        leader = self.leader   # (takes the lock itself)
        with self.lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                self.live_uavs.discard(uav)
                if uav == self.coordinator and leader and self.live_uavs and not self.mission_over.is_set():
                    propose = min(self.live_uavs)
            else:
                self.live_uavs.add(uav)
        if propose is not None:
            # no proposer in it: the same decision from the standby is the same transaction,
            # which the ledger orders once
            self._propose(f"coordinator region={self.cfg.region} uav={propose} was={uav}".encode(), propose)

    def _on_global(self, sample) -> None:
        try:
            m = wire.decode(sample.payload.to_bytes(), wire.ModelUpdate)
        except WireError:
            with self.lock:
                self.malformed += 1
            return
        if (m.region != GLOBAL_REGION or m.theta.shape != self.agg.theta.shape
                or m.version > self.global_version + wire.MAX_VERSION_AHEAD):
            with self.lock:
                self.malformed += 1
            return
        if m.version <= self.global_version:
            return
        with self.lock:
            self.global_version = m.version
            self.agg.adopt(m.theta)
        self._publish_model()

    def _on_regional_model(self, sample) -> None:
        try:
            m = wire.decode(sample.payload.to_bytes(), wire.ModelUpdate)
            if m.region >= self.cfg.regions or m.theta.shape != self.agg.theta.shape:
                raise WireError(f"model of region {m.region}: not one of the run's {self.cfg.regions}, or another shape")
        except WireError:
            with self.lock:
                self.malformed += 1
            return
        if m.region >= 0:
            with self.lock:
                self.regional_models[m.region] = m.theta.astype(np.float64)

    # ------------------------------------------------------------ outputs
    @property
    def leader(self) -> bool:
        with self.lock:
            live = set(self.live_servers) | {self.cfg.index}
        return self.cfg.index == min(live)

    def _publish_model(self) -> None:
        if not self.leader:
            return
        with self.lock:
            msg = wire.ModelUpdate(self.name, self.cfg.region, self.agg.version, self.agg.theta.astype(np.float32), self.name)
            self.model_log.append({"t": round(time.monotonic() - self.t0, 3), "version": self.agg.version})
        self.pub_model.put(wire.encode(msg))
        self.published += 1

    def threat(self) -> wire.Threat:
        with self.lock:
            v = list(self.verdicts)
            r_reject = 1.0 - (sum(v) / len(v)) if v else 0.0
            d = list(self.discrepancy_msgs)
            d_anomaly = sum(d) / len(d) if d else 0.0
            # the updates the network lost, from the UAVs' release numbers (it was the
            # arrival rate against the send period in wall-clock time: in a lockstep run,
            # whose simulated seconds take longer than wall ones, and while UAVs had no
            # experience to send yet, that read as 40-100 % loss in a clean region)
            c_comm = sequence_loss(self.seqs.values())
        theta = threat_score(r_reject, d_anomaly, c_comm)
        return wire.Threat(self.name, self.cfg.region, theta, r_reject, d_anomaly, c_comm)

    def tick(self, last: dict) -> None:
        now = time.monotonic()
        with self.lock:
            due = [tx for tx, t in self.unordered.items() if now - t > RESUBMIT_S]
            self.resubmitted += len(due)
        for tx in due:
            self._submit(tx, self.resubmitted)   # through another peer this time
        if now - last["threat"] >= self.cfg.threat_period_s:
            last["threat"] = now
            th = self.threat()
            self.threat_log.append({"t": round(now - self.t0, 3), "theta": round(th.theta, 4), "r_reject": round(th.r_reject, 4),
                                    "d_anomaly": round(th.d_anomaly, 4), "c_comm": round(th.c_comm, 4),
                                    "leader": self.leader})
            if self.leader:
                if self.leader_since is None:
                    self.leader_since = now - self.t0
                self.pub_threat.put(wire.encode(th))
        if (self.cfg.regions == 1 and self.cfg.ledger.enabled and self.leader
                and now - last["global"] >= self.cfg.global_period_s):
            # one region: its model is the swarm's; adopting a checkpoint is still a decision
            last["global"] = now
            with self.lock:
                version, theta = self.agg.version, self.agg.theta.astype(np.float32)
            if version > 0 and version not in self.checkpoints:
                digest = hashlib.sha256(theta.tobytes()).hexdigest()
                self.checkpoints[version] = digest
                self._propose(f"adopt model region=0 version={version} sha256={digest} by={self.name}".encode(), version)
        if self.cfg.region == 0 and self.cfg.regions > 1 and now - last["global"] >= self.cfg.global_period_s:
            last["global"] = now
            with self.lock:
                models = dict(self.regional_models)
                models[0] = self.agg.theta.copy()
            if len(models) >= 2 and self.leader:
                # the coordinate-wise median of parts within the trust region may lie outside
                # it: bounded here, so that the model published and hashed is the one adopted
                merged, _ = self.agg.within_trust(np.median(np.stack(list(models.values())), axis=0))
                version = self.global_version + 1
                self.s.put(self.k.model(GLOBAL_REGION), wire.encode(
                    wire.ModelUpdate(self.name, GLOBAL_REGION, version, merged.astype(np.float32), self.name)))
                if self.cfg.ledger.enabled:
                    digest = hashlib.sha256(merged.astype(np.float32).tobytes()).hexdigest()
                    with self.lock:
                        self.checkpoints[version] = digest
                    self._propose(f"adopt model version={version} sha256={digest} by={self.name}".encode(), version)

    def results(self) -> dict:
        with self.lock:
            return {"server": self.name, "region": self.cfg.region, "index": self.cfg.index, "aggregation": self.cfg.aggregation,
                    "members": sorted(self.members), "version": self.agg.version, "f": self.agg.f, "quorum": self.agg.quorum,
                    "accepted": {str(k): v for k, v in self.agg.accepted.items()},
                    "rejected": {str(k): v for k, v in self.agg.rejected.items()},
                    "rejected_persistent": {str(k): v for k, v in self.agg.rejected_persistent.items()},
                    "rejected_repeat": {str(k): v for k, v in self.agg.rejected_repeat.items()},
                    "rejected_why": {str(k): v for k, v in self.agg.rejected_why.items()},
                    "epsilon_spent": {str(k): round(v, 4) for k, v in self.epsilon.items()},
                    "threat": self.threat_log, "models": self.model_log, "published": self.published,
                    "leader_since_s": self.leader_since, "malformed": self.malformed,
                    "callback_errors": dict(self.errors.counts),
                    "ordered_copies": self.ordered.counts if self.ordered else None,
                    "policy_refused": sum(self.agg.rejected_as(POLICY_REFUSED).values()),
                    "quarantine_proposed": self.proposed,
                    "quarantine_effective": self.quarantine_effective, "decisions_resubmitted": self.resubmitted,
                    "models_adopted": list(self.adopted), "coordinator": self.coordinator,
                    "coordinator_changes": list(self.coordinator_changes),
                    "trust_radius": self.trust_radius, "trust_bounded": self.agg.bounded,
                    "from_theta0": round(float(np.linalg.norm(self.agg.theta - self.agg.anchor)), 6),
                    "theta": self.agg.theta.round(6).tolist()}

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.pub_model.undeclare()
        self.pub_threat.undeclare()


def main(cfg: ServerConfig) -> int:
    from hfgat.report import send_report
    from hfgat.zconf import client_config

    die_with_parent()
    stop = install_stop_handlers()
    keys = Keys(cfg.run)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    ident = load_identity(cfg.identity, cn=region_cn(cfg.region, cfg.index), run=cfg.run) if cfg.identity else None
    with zenoh.open(client_config(list(cfg.connect), ident)) as session:
        srv = RegionalServer(cfg, session, keys)
        token = session.liveliness().declare_token(keys.alive("region", f"{cfg.region}.{cfg.index}"))
        last = {"threat": 0.0, "global": time.monotonic()}
        try:
            srv._publish_model()  # the initial model, version 0
            while not stop.wait(0.1) and not (cfg.exit_at_done and srv.mission_over.is_set()):
                srv.tick(last)
        finally:
            res = srv.results()
            (out / f"{srv.name}.json").write_text(json.dumps(res, indent=1))
            if cfg.report and ident is not None:
                send_report(session, keys, region_cn(cfg.region, cfg.index), res, ident.control_key())
            token.undeclare()
            srv.close()
    return 0


def validate_config(cfg: ServerConfig) -> None:
    if cfg.aggregation not in AGGREGATIONS:
        raise ConfigError(f"aggregation: expected one of {', '.join(AGGREGATIONS)} (got {cfg.aggregation!r})")
    parse_dp(cfg.dp)
    if cfg.trust_radius is not None and not 0 <= cfg.trust_radius <= 100:
        raise ConfigError(f"trust_radius: expected 0 (none) to 100 (got {cfg.trust_radius})")
    cfg.ledger.check()
    stream = cfg.ledger.decision_stream("check")
    if stream is not None and not 0 <= cfg.region < len(stream.authorities):
        raise ConfigError(f"ledger.authority_keys: one per region, and region {cfg.region} has none")
    if stream is not None and public_bytes(_authority(cfg)) != stream.authorities[cfg.region]:
        raise ConfigError(f"authority key of region {cfg.region} is not the one in ledger.authority_keys")
    if cfg.identity:
        load_identity(cfg.identity, cn=region_cn(cfg.region, cfg.index), run=cfg.run)


def _authority(cfg: ServerConfig):
    """This region's authority key (the decisions its servers propose are signed with it)."""
    if cfg.authority_key_file:
        return load_key(cfg.authority_key_file, "authority_key_file")
    return region_key(cfg.seed, cfg.region)


def cli(argv: list[str] | None = None) -> int:
    cfg = config_file_cli("regional_server", "HF-GAT regional server", ServerConfig, argv, validate_config)
    return cfg if isinstance(cfg, int) else main(cfg)
