"""A ledger peer process: hashgraph consensus over Zenoh gossip for the swarm's critical
decisions, a witnessed audit log of the UAVs' critical events, and a DHT node that
stores their audit records.

``LedgerPeer`` wires its components to the peer's Zenoh keys and runs the loops: the
gossip (``ledger.gossip`` decides, relay or push; ``ledger.gossiper`` sends), the
submission pool (``ledger.pool``), the signed ordered output (``ledger.ordered``), the
blockchain-logging baseline (``ledger.chain_log``), the witnessed log and its co-signed
tree heads (``ledger.witnessed_log``), proof intake and audit records (``ledger.intake``).
``python -m ledger`` runs one (``cli``). The measurements behind its defaults are in
docs/design-decisions-ledger.md.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import zenoh
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from hfgat import wire
from hfgat.config import config_file_cli
from hfgat.control import ControlKey
from hfgat.errors import ConfigError, WireError
from hfgat.fields import int_in
from hfgat.identity import key_list_file, load_key, peer_key, public_bytes, public_keys
from hfgat.keys import Keys
from hfgat.membership import LedgerMembership
from hfgat.pki import ledger_cn, load_identity
from hfgat.proc import die_with_parent, install_stop_handlers

from .chain_log import ChainLog
from .dht import DHTNode, DHTParams
from .gossiper import Gossiper
from .hashgraph import Hashgraph
from .intake import Intake
from .kademlia import node_id
from .meter import Meter, guarded
from .ordered import OrderedOutput
from .pool import SubmissionPool
from .witnessed_log import WitnessedLog

STH_INTERVAL_S = 1.0
"""default of ``PeerConfig.sth_interval_s``: a log asks its witnesses to co-sign its head
at most this often: entries batch up, a tree head's signatures are shared by every entry
under it, and an audit record is still written within about this long of its event"""
DRAIN_S = 1.0
"""on stop, how long a peer goes on serving (co-signing, DHT stores) while it asks for a
last tree head and writes its last audit records: the peers of a run stop together, and
each needs the others' signatures and replicas for its last entries"""


def identity(cfg: "PeerConfig") -> tuple[Ed25519PrivateKey, list[bytes]]:
    """This peer's key and the members' public keys (index order): the key from
    ``key_file`` (else derived from the run seed), the members' from ``ledger.peer_keys``
    (else derived from the seed). ConfigError if they disagree."""
    m = cfg.ledger
    m.check("ledger", member=True)
    if cfg.key_file and not m.peer_keys:
        raise ConfigError("key_file and ledger.peer_keys (--members): give both (this peer's private key and "
                          "every member's public key)")
    key = load_key(cfg.key_file) if cfg.key_file else peer_key(cfg.seed, cfg.index)
    if not m.peer_keys:
        return key, [public_bytes(peer_key(cfg.seed, i)) for i in range(m.peers)]
    pubs = public_keys(m.peer_keys)
    if public_bytes(key) != pubs[cfg.index]:
        raise ConfigError(f"{'key_file' if cfg.key_file else 'the key the run seed derives'}: its public key is not "
                          f"member {cfg.index}'s in ledger.peer_keys")
    return key, pubs


@dataclass(frozen=True)
class PeerConfig:
    run: str
    """run id"""
    connect: tuple[str, ...]
    """Zenoh router endpoints"""
    index: int
    """this peer's index in the membership"""
    ledger: LedgerMembership
    """the membership: number of members, their public keys (hex, index order; () :
    derived from ``seed``, or give them with ``key_file``) and the regions' authority keys
    (a decision is taken, submitted or pooled by a member, only if the region it concerns
    signed it, so non-members cannot fill the consensus with decisions nobody would act
    on; () : every decision)"""
    seed: int = 0
    """run seed (identities)"""
    gossip_ms: float = 1000.0
    """gossip period while idle (no decision waiting for its order), ms. Idle gossip only
    keeps the graph growing: a submission makes its peer busy at once, and every peer
    that inserts an event carrying it turns busy too, so the latency is set by the busy
    period, and a long idle period keeps an idle network cheap"""
    busy_gossip_ms: float = 5.0
    """gossip period while a decision waits for its order (and at once on a submission):
    consensus needs a few rounds of gossip, so this sets the latency; idle peers stay cheap.
    Much shorter saturates a small machine and is slower"""
    out: str = ""
    """directory for this peer's results ("" : none)"""
    rpc_timeout_ms: float = 150.0
    """DHT: per-RPC timeout"""
    republish_s: float = 30.0
    """DHT: period of re-storing the records this peer holds"""
    fanout: int = 1
    """push: peers each gossip tick syncs to (random, distinct)"""
    gossip: str = "relay"
    """relay or push (``ledger.gossip``): relay orders a decision in far fewer events;
    push is kept as the baseline"""
    relay_stall_ms: float = 10.0
    """relay: a busy peer that hears no event for this long (times 1 to 2, at random, so
    that one peer and not all bridge a stall) makes an event and names the next member.
    Several hops long: a named peer can wait a few ms for a core, and a needless bridge
    starts a second chain that costs more than it saves"""

    uav_keys: str = ""
    """a JSON file of the UAVs' public keys (hex, by UAV id; ``hfgat run`` writes
    ledger/uavs.json): a critical event is taken only if signed by its UAV's key. "" :
    any key the submission carries (UAVs not known in advance; the record then proves
    only that its key's holder signed it)"""
    identity: str = ""
    """an enrolled identity's directory (hfgat enroll): mutual TLS on every link"""
    control_pub: str = ""
    """the public key (hex) that signs the world's done: with it the peer ends when the
    mission does (a peer on its own host); "" : it runs until stopped"""
    report: bool = False
    """with ``identity``: at the end, send its results as its signed report to the world"""
    key_file: str = ""
    """this peer's Ed25519 private key (PEM or 32 raw bytes), with ``ledger.peer_keys``;
    "" : derived from ``seed``"""

    sth_interval_s: float = STH_INTERVAL_S
    """audit log: how often at most this peer's log asks for a co-signed tree head, so at
    most how long a taken critical event waits for its audit record (plus one round of
    co-signing and the DHT store); a longer interval shares each round among more entries
    (less CPU and fewer bytes per entry)"""

    behaviour: str = "honest"
    """honest, or fork (Byzantine, for tests and benchmarks: every 5th event it signs a
    second one on the same self-parent and gives it to one peer)"""

    @property
    def peers(self) -> int:
        """the number of members (the gossip components read it from the config)"""
        return self.ledger.peers


class LedgerPeer:
    """One member of the ledger: its components, wired to this peer's Zenoh keys."""

    def __init__(self, cfg: PeerConfig, session, keys: Keys) -> None:
        self.cfg, self.s, self.k = cfg, session, keys
        self.key, self.peer_pubs = identity(cfg)
        uav_pubs = public_keys(key_list_file(cfg.uav_keys, "uav_keys")) if cfg.uav_keys else None
        authorities = (public_keys(cfg.ledger.authority_keys, "ledger.authority_keys")
                       if cfg.ledger.authority_keys else None)
        others = [j for j in range(cfg.peers) if j != cfg.index]
        block = zenoh.CongestionControl.BLOCK
        self.pubs = {j: session.declare_publisher(keys.ledger_sync(j)) for j in others}
        self.pub_order = session.declare_publisher(keys.ledger_ordered(cfg.index), congestion_control=block)
        # not to this peer's own subscriber (it would only decode its own event again)
        self.pub_events = (session.declare_publisher(keys.ledger_events, express=True, congestion_control=block,
                                                     allowed_destination=zenoh.Locality.REMOTE)
                           if cfg.gossip == "relay" else None)
        self.pub_sth = {j: session.declare_publisher(keys.ledger_sth(j), congestion_control=block) for j in others}

        self.lock = threading.Lock()
        """one lock over every component's state (the Zenoh callbacks, the run loop and the
        worker run on threads of their own)"""
        self.meter = Meter(cfg.index, self.lock)
        self.hg = Hashgraph(self.peer_pubs)
        self.dht = DHTNode(session, keys, self.key, DHTParams(rpc_timeout_ms=cfg.rpc_timeout_ms,
                                                                  republish_s=cfg.republish_s))
        self.dht_peers = [node_id(p) for i, p in enumerate(self.peer_pubs) if i != cfg.index]
        self.log = WitnessedLog(cfg.index, self.key, self.peer_pubs, self.pub_sth, self.meter, self.lock,
                                cfg.sth_interval_s, lambda size: self.intake.audit_due(size))
        self.intake = Intake(cfg.index, self.key, uav_pubs, self.log, self.dht, self.meter, self.lock, cfg.out)
        self.chain = ChainLog(self.intake.check_submission)
        self.pool = SubmissionPool(authorities, keys.base)
        self.ordered = OrderedOutput(cfg.index, self.key, keys.base, self.pub_order, self.meter, self.pool,
                                     self.chain.ordered)
        self.gossip = Gossiper(cfg, self.key, self.hg, self.lock, self.meter, self.pool, self.ordered, self.pubs,
                               self.pub_events)

        self.subs = [session.declare_subscriber(keys.ledger_sync(cfg.index), self._on_sync),
                     session.declare_subscriber(keys.ledger_submit(cfg.index), self._on_submit),
                     session.declare_subscriber(keys.ledger_store(cfg.index), self._on_store),
                     session.declare_subscriber(keys.ledger_sth(cfg.index), self._on_sth)]
        with self.lock:
            first = self.gossip.create(None)
        if self.gossip.relaying:
            self.subs.append(session.declare_subscriber(keys.ledger_events, self._on_relay))
            self.subs.append(session.liveliness().declare_subscriber(keys.alive("ledger", "*"), self._on_alive,
                                                                     history=True))
            self.gossip.relay_out(first)

    # ------------------------------------------------------------ Zenoh callbacks
    @guarded("sync")
    def _on_sync(self, sample) -> None:
        self.gossip.on_sync(sample.payload.to_bytes())

    @guarded("events")
    def _on_relay(self, sample) -> None:
        self.gossip.on_relay(sample.payload.to_bytes())

    @guarded("submit")
    def _on_submit(self, sample) -> None:
        self.gossip.on_submit(sample.payload.to_bytes())

    @guarded("alive")
    def _on_alive(self, sample) -> None:
        """A member's liveliness token came or went (a crashed peer's goes within ms
        through the router). A token that names no member of the run is ignored and
        counted."""
        try:
            role, ident = self.k.parse_alive(str(sample.key_expr))
            if role != "ledger" or not ident.isdigit() or len(ident) > 6:
                raise WireError(f"not a ledger member's token: {ident[:20]!r}")
            j = int_in(int(ident), "ledger token", 0, self.cfg.peers)
        except WireError:
            return self.meter.malformed_message("alive")
        self.gossip.member_alive(j, sample.kind != zenoh.SampleKind.DELETE)

    @guarded("sth")
    def _on_sth(self, sample) -> None:
        self.log.on_sth(sample.payload.to_bytes())

    @guarded("store")
    def _on_store(self, sample) -> None:
        self.intake.on_store(sample.payload.to_bytes())

    # ------------------------------------------------------------ the loops
    def run(self, stop: threading.Event) -> None:
        """Gossip until stopped. push: every ``gossip_ms`` when idle, every
        ``busy_gossip_ms`` while a decision waits for its order, and at once when one is
        submitted. relay: the chain runs on the callbacks; here, fork evidence, the stall
        timer while busy, and anti-entropy push-syncs every ``gossip_ms`` when idle."""
        if self.gossip.relaying:
            last_sync = [time.monotonic()]
            while not stop.is_set():
                if self._relay_step(stop, last_sync) is None:
                    stop.wait(0.01)             # it raised (counted): do not spin
            return
        kick = self.gossip.kick
        while not stop.is_set():
            period = self.cfg.busy_gossip_ms if self.gossip.busy() else self.cfg.gossip_ms
            kick.wait(period / 1000.0)
            kick.clear()
            if not stop.is_set():
                self._gossip_step()

    @guarded("loop")
    def _gossip_step(self) -> None:
        self.gossip.gossip_once()

    @guarded("loop")
    def _relay_step(self, stop: threading.Event, last: list[float]) -> bool:
        """One turn of the relay run loop; True (None if it raised)."""
        return self.gossip.relay_step(stop, last)

    def work(self, stop: threading.Event) -> None:
        """The worker thread: DHT bootstrap, proofs, audit records, republishing (all the
        blocking network calls, kept off Zenoh's callback threads)."""
        while not stop.is_set() and not self._bootstrap():
            stop.wait(0.2)
        while not stop.is_set():
            self._work_once()
            self._republish()
        # stopping: the last entries' tree head and audit records (the process serves its
        # callbacks meanwhile; see DRAIN_S)
        end = time.monotonic() + DRAIN_S
        while time.monotonic() < end:
            self._work_once(now_please=True)

    @guarded("worker")
    def _bootstrap(self) -> bool:
        return self.dht.bootstrap(self.dht_peers) > 0

    @guarded("worker")
    def _republish(self) -> None:
        self.dht.republish()

    @guarded("worker")
    def _work_once(self, now_please: bool = False) -> None:
        self.intake.work_once(now_please)

    # ------------------------------------------------------------ results
    def results(self) -> dict:
        with self.lock:
            hg, ordered, dht = self.hg, self.ordered, self.dht
            dht_errors = dht.stats.get("callback_errors", 0)
            return {"peer": self.cfg.index, "events": len(hg.nodes), "rounds": hg.max_round,
                    "ordered_events": len(hg.order), "ordered_transactions": ordered.published,
                    "ordered_by_kind": dict(ordered.kinds), "ordered_at": dict(ordered.ordered_at),
                    "order": [h.hex() for h in hg.order], "consensus_latency_ms": ordered.latency_ms,
                    "forkers": sorted(hg.forkers),
                    # every message dropped for failing its schema, on any key, the DHT's
                    # RPCs included (a launcher sums these over every process kind)
                    "malformed": self.meter.malformed + dht.stats["malformed"],
                    "malformed_by_key": {**self.meter.malformed_by_key, "dht": dht.stats["malformed"]},
                    "callback_errors": self.meter.errors.total + dht_errors,
                    "callback_errors_by_where": {**self.meter.errors.counts,
                                                 **({"dht": dht_errors} if dht_errors else {})},
                    "gossip": self.cfg.gossip, "relay": dict(self.gossip.relay.counts),
                    "members_gone": sorted(self.gossip.relay.gone),
                    "audit": {**self.intake.counts, **self.log.counts, "chain_invalid": self.chain.invalid,
                              **self.pool.counts, "reject_reasons": dict(self.intake.reject_reasons),
                              **self.log.results(), "record_delays_ms": list(self.intake.delays_ms)},
                    "chain": self.chain.results(),
                    "bytes_sent": dict(self.meter.bytes_sent), "cpu_s": round(time.process_time(), 3),
                    "dht": {**dht.stats, "records_held": len(dht.store), "routing_table": len(dht.table),
                            "public_key": self.peer_pubs[self.cfg.index].hex()}}

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        for p in self.pubs.values():
            p.undeclare()
        self.pub_order.undeclare()
        if self.pub_events is not None:
            self.pub_events.undeclare()
        for p in self.pub_sth.values():
            p.undeclare()
        self.dht.close()


def _on_done(raw: bytes, control: ControlKey, stop: threading.Event, peer: "LedgerPeer") -> None:
    """The world's signed done ends this peer; anything else on the key is counted."""
    try:
        wire.decode(raw, wire.Done, verify=control)
    except WireError:
        peer.meter.malformed_message("done")
        return
    stop.set()


def main(cfg: PeerConfig) -> int:
    from hfgat.report import send_report
    from hfgat.zconf import client_config, lean_runtime

    lean_runtime()
    die_with_parent()
    stop = install_stop_handlers()
    keys = Keys(cfg.run)
    ident = load_identity(cfg.identity, cn=ledger_cn(cfg.index), run=cfg.run) if cfg.identity else None
    with zenoh.open(client_config(list(cfg.connect), ident)) as session:
        peer = LedgerPeer(cfg, session, keys)
        worker = threading.Thread(target=peer.work, args=(stop,), name="ledger-worker", daemon=True)
        worker.start()
        token = session.liveliness().declare_token(keys.alive("ledger", cfg.index))
        stopper = threading.Thread(target=lambda: (stop.wait(), peer.gossip.kick.set()), daemon=True)
        stopper.start()
        world = ControlKey(keys.base, cfg.control_pub) if cfg.control_pub else None
        done = (session.declare_subscriber(keys.ctl_done, peer.meter.errors.guard(
            "done", lambda smp: _on_done(smp.payload.to_bytes(), world, stop, peer))) if world else None)
        try:
            peer.run(stop)
        finally:
            stop.set()
            worker.join(DRAIN_S + 5.0)
            peer.intake.drop_queued()
            res = peer.results()
            if cfg.out:
                Path(cfg.out).mkdir(parents=True, exist_ok=True)
                (Path(cfg.out) / f"ledger-{cfg.index}.json").write_text(json.dumps(res))
            if cfg.report and ident is not None:
                send_report(session, keys, ledger_cn(cfg.index), res, ident.control_key())
            if done is not None:
                done.undeclare()
            token.undeclare()
            peer.close()
    return 0


def validate_config(cfg: PeerConfig) -> None:
    if not 0 <= cfg.index < cfg.peers or cfg.peers < 4:
        raise ConfigError(f"need 4 or more peers and 0 <= index < peers (got index {cfg.index} of {cfg.peers})")
    if not 1 <= cfg.fanout < cfg.peers:
        raise ConfigError(f"fanout: expected 1 to peers - 1 (got {cfg.fanout})")
    if cfg.gossip not in ("relay", "push"):
        raise ConfigError(f"gossip: expected relay or push (got {cfg.gossip!r})")
    if cfg.relay_stall_ms <= 0:
        raise ConfigError(f"relay_stall_ms: expected > 0 (got {cfg.relay_stall_ms})")
    if not 0 < cfg.sth_interval_s <= 3600:
        raise ConfigError(f"sth_interval_s: expected more than 0 and at most 3600 seconds (got {cfg.sth_interval_s})")
    if cfg.behaviour not in ("honest", "fork"):
        raise ConfigError(f"behaviour: expected honest or fork (got {cfg.behaviour!r})")
    identity(cfg)
    if cfg.identity:
        load_identity(cfg.identity, cn=ledger_cn(cfg.index), run=cfg.run)
    if cfg.uav_keys:
        key_list_file(cfg.uav_keys, "uav_keys")


def cli(argv: list[str] | None = None) -> int:
    cfg = config_file_cli("ledger", "HF-GAT ledger peer", PeerConfig, argv, validate_config)
    return cfg if isinstance(cfg, int) else main(cfg)


if __name__ == "__main__":
    sys.exit(cli())
