"""A ledger peer process: hashgraph consensus over real network gossip (Zenoh).

Two gossip modes (``PeerConfig.gossip``); the graph, its rules and the order are the same.

``relay`` (default): every new event is pushed at once to every member (one put on
``ledger/events``, fanned out by the router), and names one member, chosen at random
among the half of the others least recently named, to create the next event; that
member makes it with the named event as its other-parent. While decisions wait for
their order the network so builds one chain of events hopping across the members, and
each event strongly sees the round's witnesses after a few hops: 7 members order an
event ~19 events after it (in-process model; random other-parents as in push-sync need
~100-126), and every event reaches every member once. A named member that does not
answer (frozen, or the message was lost) is bridged: its namer sends the message again
after 3 times the mean answer time (at least 6 ms), and any busy peer that hears no
event for ``relay_stall_ms`` (randomised) makes one and names another; the silent member
is then passed over for a second by every peer (the bridging message says so), and a
member whose liveliness token has gone (crashed), or that is known to fork, is not named at all. A peer that
receives an event whose parents it lacks asks the sender for them. Extra chains (two peers bridged one stall)
die out: a named member whose latest event is younger than the naming one ignores the
name. A named member with no decision waiting answers while the naming message's
``want`` budget lasts (``peers`` from a member that waits for an order, one less per
hop after it): the chain ends within ``peers`` hops of the last waiting member's event.
Idle, a peer sends push-syncs (below) every ``gossip_ms`` as anti-entropy, without
making events.

``push``: push-sync with random peer choice, as in Baird's protocol: every ``gossip_ms``
(``busy_gossip_ms`` while a decision waits for its order) a peer picks a random other
member j and sends it the events j lacks (judged from the ancestry vector j sent
last); j inserts them, then creates a new event whose other-parent is the sender's
latest event. Each event reaches a member 2-3 times; kept as the baseline of relay.

In both, a decision is submitted through any one peer (``ledger/submit/<j>``) and goes
into an event of that peer at once; in relay, while a chain runs, that peer also pushes a
small decision (POOL_TX_BYTES) to every member, and the next member the chain names puts
it into its event (it no longer waits for the chain to name its own peer, 3.7 hops p50). Each peer publishes the ordered transactions (each
once) on ``ledger/ordered/<i>``, numbered and signed; a process acts on a decision once
f + 1 peers signed it at the same position (``hfgat.decisions.OrderedQuorum``).

Why Zenoh rather than raw sockets: the swarm's processes already share the routers,
liveliness tokens give membership health for free, the router fans a relayed event out
to every member (the sender puts once), and a peer on another host only needs a router
endpoint. Lost messages are harmless: a missing parent is asked for, a lost name is
bridged by the stall timer, push-syncs resend what a peer still lacks, and an event
whose parents have not arrived waits in a buffer.
"""

from __future__ import annotations

import hashlib
import json
import random
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import zenoh
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from hfgat.config import config_file_cli
from hfgat.decisions import authorize, ordered_message
from hfgat.errors import ConfigError, WireError
from hfgat.identity import key_list_file, load_key, peer_key, public_keys
from hfgat.keys import Keys
from hfgat.proc import die_with_parent, install_stop_handlers

from .dht import DHTNode, DHTParams
from .hashgraph import Event, Hashgraph, HashgraphError, make_event
from .gossip import (IN_FLIGHT_S, LINGER_S, RELAY_SYNC_S, Buffer, Evidence, Holdings, Relay, held,
                     held_vector, newest_other, push_targets)
from .gossip import fill as fill_events
from .kademlia import node_id
from .meter import Meter, guarded
from .messages import (MAX_EVENT_TXS, POOL_TX_BYTES, check_decision, decode_event, parse_relay, parse_sync,
                       relay_message, sync_message)
from .chain_log import ChainLog
from .intake import Intake
from .records import int_in, public_bytes
from .witnessed_log import WitnessedLog

MAX_ORDERED_AT = 100_000
MAX_JOBS = 2000
POOL_MAX = 1000
POOL_S = 5.0
"""a pooled decision is dropped after this long (its own peer still holds it)"""
STH_INTERVAL_S = 1.0
"""default of ``PeerConfig.sth_interval_s``: a log asks its witnesses to co-sign its head
at most this often: entries batch up, and
a tree head's signatures are shared by every entry under it. 1 s rather than 50 ms: with
a few critical events per second per peer, 50 ms gave every entry a co-signing round of
its own (12 messages, 13 signatures checked), a fifth of the audit path's CPU per event
(bench ledger, audit overhead); an audit record is written at most ~1 s after its event
(Certificate Transparency allows a log 24 h). ``bench ledger-audit --sth-intervals``
measures the trade between the two"""
DRAIN_S = 1.0
"""on stop, how long a peer goes on serving (co-signing, DHT stores) while it asks for a
last tree head and writes its last audit records: the peers of a run stop together, and
each needs the others' signatures and replicas for its last entries"""


def identity(cfg: "PeerConfig") -> tuple[Ed25519PrivateKey, list[bytes]]:
    """This peer's key and the members' public keys (index order): from ``key_file`` and
    ``members`` when given, else derived from the run seed. ConfigError if they disagree."""
    if not cfg.key_file and not cfg.members:
        return peer_key(cfg.seed, cfg.index), [public_bytes(peer_key(cfg.seed, i)) for i in range(cfg.peers)]
    if not (cfg.key_file and cfg.members):
        raise ConfigError("key_file and members: give both (this peer's private key and every member's public key)")
    pubs = public_keys(cfg.members, "members")
    if len(pubs) != cfg.peers or len(set(pubs)) != len(pubs):
        raise ConfigError(f"members: {cfg.peers} distinct public keys, one per peer (got {len(pubs)}, "
                          f"{len(set(pubs))} distinct)")
    key = load_key(cfg.key_file)
    if public_bytes(key) != pubs[cfg.index]:
        raise ConfigError(f"key_file: its public key is not member {cfg.index}'s in members")
    return key, pubs


@dataclass(frozen=True)
class PeerConfig:
    run: str
    """run id"""
    connect: tuple[str, ...]
    """Zenoh router endpoints"""
    index: int
    """this peer's index in the membership"""
    peers: int
    """number of members"""
    seed: int = 0
    """run seed (identities)"""
    gossip_ms: float = 1000.0
    """gossip period while idle (no decision waiting for its order), ms. Idle gossip only
    keeps the graph growing: a submission makes its peer busy at once, and every peer
    that inserts an event carrying it turns busy too, so the latency is set by the busy
    period (clean 7-peer p50 134-168 ms at idle 1000 ms against 142-172 ms at 100, three
    runs each, here). An idle 7-peer network costs 0.05 cores at 1000 ms, 0.18 at 100 ms
    and 1.4 at 20 ms (bench ledger, audit overhead's idle network)"""
    busy_gossip_ms: float = 5.0
    """gossip period while a decision waits for its order (and at once on a submission):
    consensus needs a few rounds of gossip, so this sets the latency; idle peers stay cheap.
    5 rather than 10 since insertion got cheaper: 7 peers then use ~1.75 of this 2-core
    machine, and 3 ms saturates it and is slower (bench ledger --gossip-sweep)"""
    out: str = ""
    """directory for this peer's results ("" : none)"""
    rpc_timeout_ms: float = 150.0
    """DHT: per-RPC timeout"""
    republish_s: float = 30.0
    """DHT: period of re-storing the records this peer holds"""
    fanout: int = 1
    """push: peers each gossip tick syncs to (random, distinct)"""
    gossip: str = "relay"
    """relay or push (module docstring): relay orders a decision in a few tens of ms on
    7 peers here, push in 130-170 ms (bench ledger); push is kept as the baseline"""
    relay_stall_ms: float = 10.0
    """relay: a busy peer that hears no event for this long (times 1 to 2, at random, so
    that one peer and not all bridge a stall) makes an event and names the next member.
    An event hop takes ~1.7 ms on this 2-core machine with 7 peers, but a named peer can
    wait several ms for a core: at 4 ms a quarter of the hops were bridged needlessly
    and the second chains cost more than they saved (7 peers: p50 93-120 ms at 4,
    45-50 at 10, 50 at 20)"""

    uav_keys: str = ""
    """a JSON file of the UAVs' public keys (hex, by UAV id; ``hfgat run`` writes
    ledger/uavs.json): a critical event is taken only if signed by its UAV's key. "" :
    any key the submission carries (UAVs not known in advance; the record then proves
    only that its key's holder signed it)"""
    authority_keys: tuple[str, ...] = ()
    """per region, the public key its servers sign their decisions with (hex): a decision
    is taken (submitted, or pooled by a member) only if the region it concerns signed it,
    so non-members cannot fill the consensus with decisions nobody would act on; () :
    every decision (benchmarks, and deployments whose decisions are not the swarm's)"""
    key_file: str = ""
    """this peer's Ed25519 private key (PEM or 32 raw bytes); "" : derived from ``seed``"""
    members: tuple[str, ...] = ()
    """every member's public key (hex, index order), with ``key_file``"""

    sth_interval_s: float = STH_INTERVAL_S
    """audit log: how often at most this peer's log asks for a co-signed tree head, so at
    most how long a taken critical event waits for its audit record (plus one round of
    co-signing and the DHT store); a longer interval shares each round among more entries
    (less CPU and fewer bytes per entry)"""

    behaviour: str = "honest"
    """honest, or fork (Byzantine, for tests and benchmarks: every 5th event it signs a
    second one on the same self-parent and gives it to one peer)"""


class LedgerPeer:
    def __init__(self, cfg: PeerConfig, session, keys: Keys) -> None:
        self.cfg, self.s, self.k = cfg, session, keys
        self.key, pubs = identity(cfg)
        uav_pubs = public_keys(key_list_file(cfg.uav_keys, "uav_keys")) if cfg.uav_keys else None
        self.authorities = public_keys(cfg.authority_keys, "authority_keys") if cfg.authority_keys else None
        self.hg = Hashgraph(pubs)
        self.lock = threading.Lock()
        self.holdings = Holdings(cfg.index, cfg.peers)
        self.buffer = Buffer(cfg.peers)
        self.pending_tx: list[bytes] = []
        self.pool: dict[bytes, float] = {}
        """relay: decisions other peers took in while a chain ran (POOL_TX_BYTES), and when"""
        self.graph_txs: dict[bytes, None] = {}
        """the transactions of the events in the graph not yet ordered (a pooled copy of
        one is not taken again)"""
        self.submitted: dict[bytes, float] = {}
        self.latency_ms: list[float] = []
        self.published = 0
        self.order_published = 0
        """positions of the consensus order published so far"""
        self.meter = Meter(cfg.index, self.lock)
        self.rng = random.Random(f"{cfg.seed}/{cfg.index}")
        self.pubs = {j: session.declare_publisher(keys.ledger_sync(j)) for j in range(cfg.peers) if j != cfg.index}
        self.pub_order = session.declare_publisher(f"{keys.base}/ledger/ordered/{cfg.index}",
                                                   congestion_control=zenoh.CongestionControl.BLOCK)
        self.subs = [session.declare_subscriber(keys.ledger_sync(cfg.index), self._on_sync),
                     session.declare_subscriber(keys.ledger_submit(cfg.index), self._on_submit)]
        self.relay = cfg.gossip == "relay"
        # not to this peer's own subscriber (it would only decode its own event again)
        self.pub_events = (session.declare_publisher(keys.ledger_events, express=True,
                                                     congestion_control=zenoh.CongestionControl.BLOCK,
                                                     allowed_destination=zenoh.Locality.REMOTE)
                           if self.relay else None)
        now = time.monotonic()
        self.last_event_at = now
        """when an event last came in or was made here (relay: the stall timer)"""
        self.relay_policy = Relay(cfg.index, cfg.peers, cfg.relay_stall_ms / 1000.0, self.rng, now)
        self.pending_since = 0.0
        """when the oldest decision still waiting for an event of this peer came"""
        self.seen_tx: set[bytes] = set()
        self.kick = threading.Event()
        self.linger_until = 0.0
        self.ordered_at: dict[str, float] = {}
        """transaction digest -> when this peer ordered it (CLOCK_MONOTONIC, shared by the
        processes of one host: benchmarks compare it across peers)"""
        self.fork_twin: Event | None = None
        """Byzantine: the second event of a fork, for one other peer"""
        self.evidence = Evidence(cfg.index, cfg.peers)
        self.in_flight: dict[bytes, float] = {}
        """events carrying transactions not yet ordered, and when they came (while any
        younger than IN_FLIGHT_S, gossip is fast)"""
        self.peer_pubs = pubs
        self.counts = {"submissions_unauthorized": 0, "submissions_ordered_already": 0, "submissions_dropped": 0}
        self.kinds: dict[str, int] = {}
        self.dht = DHTNode(session, keys.base, self.key, DHTParams(rpc_timeout_ms=cfg.rpc_timeout_ms,
                                                                  republish_s=cfg.republish_s))
        self.dht_peers = [node_id(p) for i, p in enumerate(pubs) if i != cfg.index]
        self.pub_sth = {j: session.declare_publisher(keys.ledger_sth(j), congestion_control=zenoh.CongestionControl.BLOCK)
                        for j in range(cfg.peers) if j != cfg.index}
        self.log = WitnessedLog(cfg.index, self.key, pubs, self.pub_sth, self.meter, self.lock, cfg.sth_interval_s,
                                lambda size: self.intake.audit_due(size))
        self.intake = Intake(cfg.index, self.key, uav_pubs, self.log, self.dht, self.meter, self.lock, cfg.out)
        self.chain = ChainLog(self.intake.check_submission)
        self.subs += [session.declare_subscriber(keys.ledger_store(cfg.index), self._on_store),
                      session.declare_subscriber(keys.ledger_sth(cfg.index), self._on_sth)]
        with self.lock:
            first = self._create(None)
        if self.relay:
            self.subs.append(session.declare_subscriber(keys.ledger_events, self._on_relay))
            self.subs.append(session.liveliness().declare_subscriber(keys.alive("ledger", "*"), self._on_alive,
                                                                     history=True))
            self._relay(first)

    def _now(self) -> int:
        return time.time_ns()

    def _make(self, other: bytes | None, exclude: tuple[bytes, ...] = ()) -> Event:
        """This peer's next event, signed, carrying the waiting transactions, its own and
        pooled ones (``exclude``: those of the event it answers, not yet in the graph).
        The event is not yet in the graph: ``_adopt`` puts it there."""
        head = self.hg.heads[self.cfg.index]
        seq = self.hg.nodes[head].ev.seq + 1 if head else 0
        if exclude:
            self.pending_tx = [t for t in self.pending_tx if t not in exclude]
        txs = self.pending_tx[:MAX_EVENT_TXS]
        self.pending_tx = self.pending_tx[MAX_EVENT_TXS:]
        self._expire_pool()
        for t in list(self.pool):
            if len(txs) >= MAX_EVENT_TXS:
                break
            del self.pool[t]
            if t not in exclude and t not in txs:
                txs.append(t)
                self.relay_policy.counts["pool_taken"] += 1
        txs = tuple(txs)
        e = make_event(self.key, self.cfg.index, seq, head or b"", other or b"", self._now(), txs)
        if self.cfg.behaviour == "fork" and seq % 5 == 4 and self.fork_twin is None:
            # Byzantine: sign a second event on the same self-parent, for one other peer
            self.fork_twin = make_event(self.key, self.cfg.index, seq, head or b"", other or b"", self._now() + 1,
                                        (b"twin",))
        return e

    def _adopt(self, e: Event) -> None:
        self.hg.insert(e, own=True)
        self._took(e)
        now = time.monotonic()
        if e.transactions:
            self.in_flight[e.hash] = now
        self.last_event_at = now
        self._publish_order()

    def _expire_pool(self) -> None:
        """Drop the pooled decisions older than POOL_S (their own peer still holds them)."""
        if self.pool:
            old = time.monotonic() - POOL_S
            for t in [t for t, at in self.pool.items() if at < old]:
                del self.pool[t]

    def _took(self, e: Event) -> None:
        """An event went into the graph: its transactions need no event of this peer."""
        for t in e.transactions:
            self.graph_txs[t] = None
            self.pool.pop(t, None)
            if t in self.pending_tx:
                self.pending_tx.remove(t)
        while len(self.graph_txs) > 4 * MAX_JOBS:
            del self.graph_txs[next(iter(self.graph_txs))]

    def _create(self, other: bytes | None) -> Event:
        e = self._make(other)
        self._adopt(e)
        return e

    def _insert_all(self, events: list[Event], checked: bytes | None = None) -> None:
        """Insert what can be, buffer the rest (``Buffer.insert``)."""
        self.buffer.insert(self.hg, events, self._inserted, lambda: self.meter.count_malformed("events_refused"), checked)

    def _inserted(self, e: Event) -> None:
        """An event of another member went into the graph."""
        self._took(e)
        self.last_event_at = now = time.monotonic()
        self.relay_policy.inserted(e, now)
        if e.transactions:
            if not self.in_flight and not self.pending_tx:
                self.kick.set()         # busy from now: gossip at once, not after the idle period
            self.in_flight[e.hash] = time.monotonic()
        if self.hg.by_creator[e.creator].get(e.seq) != e.hash:
            self.evidence.events.append(e)     # the second twin of a fork
            self.kick.set()

    @guarded("sync")
    def _on_sync(self, sample) -> None:
        try:
            sender, last, head, raw, want = parse_sync(sample.payload.to_bytes(), self.cfg.peers)
            events = [decode_event(x, self.cfg.peers) for x in raw if not held(self.hg, x, self.cfg.peers)]
        except WireError:
            return self.meter.malformed_message("sync")
        with self.lock:
            self._insert_all(events)
            self.holdings.heard(sender, last)
            e = None
            rp = self.relay_policy
            if not self.relay and head is not None and self.hg.has(head):
                self._create(head)      # push-sync: the receiver makes the next event
            elif rp.named_by is not None and self.hg.has(rp.named_by):
                if self._should_answer(self.hg.nodes[rp.named_by].ev, rp.named_want):
                    e = self._create(rp.named_by)
            self._publish_order()
            fill = fill_events(self.hg, want)
        if fill and sender != self.cfg.index:
            self.meter.send(self.pubs[sender], self._sync_payload(fill), "gossip")
        if e is not None:
            self._relay(e)

    # ------------------------------------------------------------ relay gossip
    @guarded("events")
    def _on_relay(self, sample) -> None:
        """A relayed event (or fork evidence) from another member; if it names this
        peer and a decision waits, the next event of the chain. The next event goes out
        before the named one is inserted: inserting (rounds, fame, order) is off the
        chain's critical path once the named event's signature and parents are checked."""
        try:
            sender, last, named, raw, want, pooled, silent = parse_relay(sample.payload.to_bytes(), self.cfg.peers)
            fresh = [(x, decode_event(x, self.cfg.peers)) for x in raw if not held(self.hg, x, self.cfg.peers)]
            events = [e for _, e in fresh]
            if fresh and fresh[-1][0] is raw[-1]:
                top = fresh[-1][1]      # the named event, last: decoded (and hashed) once
            else:
                top = decode_event(raw[-1], self.cfg.peers) if raw else None
        except WireError:
            return self.meter.malformed_message("events")
        if sender == self.cfg.index:
            return                      # our own put, delivered to our own subscriber
        ask = None
        with self.lock:
            now = time.monotonic()
            checked = nxt = None
            if named == self.cfg.index and top is not None and events and events[-1].hash == top.hash \
                    and self._insertable(top):
                checked = top.hash
                if self._should_answer(top, want):
                    nxt = self._make(top.hash, top.transactions)
                    self._put_relay(nxt, self._relay_payload(nxt, top))
            self._insert_all(events, checked)
            self.holdings.heard(sender, last)      # what it held when it sent this
            self.holdings.relayed(self.hg, events, sender)
            rp = self.relay_policy
            if named >= 0:
                rp.named(named, now)
            for t in pooled:
                if t in self.graph_txs or len(self.pool) >= POOL_MAX or hashlib.sha256(t).digest() in self.seen_tx:
                    continue
                if self._authorized(t):
                    self.pool.setdefault(t, now)
                else:
                    self.counts["submissions_unauthorized"] += 1
            if silent is not None:
                rp.told_silent(silent, now)
            if nxt is not None:
                self._adopt(nxt)
                self._send_twin()
            elif named == self.cfg.index and top is not None and checked is None:
                if self.hg.has(top.hash):
                    if self._should_answer(top, want):     # held already (came in a repair)
                        e = self._create(top.hash)
                        self._put_relay(e, self._relay_payload(e))
                        self._send_twin()
                else:
                    rp.named_early(top.hash, want)    # its parents were lost: answer once they come
            if self.buffer.waiting and rp.ask_due(now):
                ask = self._sync_payload([])    # what we hold, and the parents we want
            self._publish_order()
        if ask:
            self.meter.send(self.pubs[sender], ask, "gossip")

    def _insertable(self, e: Event) -> bool:
        """Whether the graph would take ``e`` now (its signature checked here, so that the
        insertion need not check it again)."""
        if self.hg.has(e.hash):
            return False
        try:
            self.hg.check(e)
        except HashgraphError:
            return False
        return True

    def _should_answer(self, top: Event, want: int = 0) -> bool:
        """Named by ``top``: whether to make the next event of the chain (``Relay.should_answer``)."""
        return self.relay_policy.should_answer(self.hg, top, self._busy(), want)

    @guarded("alive")
    def _on_alive(self, sample) -> None:
        """A member's liveliness token came or went (a crashed peer's goes within ms
        through the router): a gone member is not named. A token that names no member of
        the run is ignored and counted."""
        try:
            role, ident = self.k.parse_alive(str(sample.key_expr))
            if role != "ledger" or not ident.isdigit() or len(ident) > 6:
                raise WireError(f"not a ledger member's token: {ident[:20]!r}")
            j = int_in(int(ident), "ledger token", 0, self.cfg.peers)
        except WireError:
            return self.meter.malformed_message("alive")
        with self.lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                self.relay_policy.gone.add(j)
            else:
                self.relay_policy.gone.discard(j)

    def _relay_payload(self, e: Event, top: Event | None = None) -> bytes:
        """The relay message of this peer's new event ``e``, naming the next event's maker,
        with what this peer holds (``top``: the event ``e`` answers, when neither is in
        the graph yet)."""
        nxt, want, silent = self.relay_policy.name(self.hg, time.monotonic())
        last = held_vector(self.hg)
        last[e.creator] = max(last[e.creator], e.seq)
        if top is not None:
            last[top.creator] = max(last[top.creator], top.seq)
        self.holdings.sent_to(self.pubs, [e])     # sent to all (a loss shows in the member's next vector)
        return relay_message(self.cfg.index, last, nxt, [e], want=want, silent=silent)

    def _relay(self, e: Event) -> None:
        """Push a new event of this peer to every member (one put; the router sends a copy
        to each), naming the next event's maker; a forker's twin goes to one peer."""
        with self.lock:
            self._put_relay(e, self._relay_payload(e))
        self._send_twin()

    def _put_relay(self, e: Event, payload: bytes) -> None:
        """Send a relay message and wait for the named member's answer (an event on top of
        ``e``): the run loop sends it again if none comes within RELAY_RETRY_S (the put or
        its delivery was lost), before the others' stall timers bridge the chain."""
        self.meter.send(self.pub_events, payload, "gossip", copies=self.cfg.peers - 1)
        self.relay_policy.sent_named(e.hash, payload, time.monotonic())

    def _send_twin(self) -> None:
        twin, self.fork_twin = self.fork_twin, None
        if twin is not None:            # Byzantine: the other twin, to one peer only
            j = self.rng.choice(list(self.pubs))
            self.meter.send(self.pubs[j], self._sync_payload([twin]), "gossip")

    def _relay_evidence(self) -> None:
        """Fork evidence not yet sent: to every member at once."""
        with self.lock:
            out = self.evidence.for_all(self.pubs)
            if not out:
                return
            payload = relay_message(self.cfg.index, held_vector(self.hg), -1, out)
        self.meter.send(self.pub_events, payload, "gossip", copies=self.cfg.peers - 1)

    def _bridge(self, count: str = "made_bridging") -> Event | None:
        """Relay: busy and no event heard for a while (the named member is gone or its
        name was lost), or a decision here waited as long: make an event, other-parent
        the newest event of another member."""
        with self.lock:
            now = time.monotonic()
            if count == "made_bridging":
                self.relay_policy.bridging(now)     # named, and no event of it since
            other = newest_other(self.hg, self.cfg.index)
            if other is None:
                return None
            self.relay_policy.counts[count] += 1
            return self._create(other)

    def _missing(self) -> list[bytes]:
        return self.buffer.missing(self.hg)

    def _sync_payload(self, events: list[Event]) -> bytes:
        head = self.hg.heads[self.cfg.index]
        if self.relay:
            last = held_vector(self.hg)
        else:
            last = self.hg.nodes[head].last if head else [-1] * self.cfg.peers
        return sync_message(self.cfg.index, last, head, events, self._missing())

    @guarded("submit")
    def _on_submit(self, sample) -> None:
        """A decision to order: into an event of this peer at once (its other-parent the
        newest event of another member this peer holds), which the fast gossip then
        carries; waiting for the next sync to arrive would cost up to the others' idle
        period. Relay, while a chain runs: into this peer's next event of the chain (it is
        named within a few hops; an event made now would only join the chain then, as that
        event's self-parent). A decision already ordered is not taken again (it would take
        effect once anyway), nor one beyond MAX_JOBS waiting here."""
        try:
            tx = check_decision(sample.payload.to_bytes())
        except WireError:
            return self.meter.malformed_message("submit")
        if not self._authorized(tx):
            with self.lock:
                self.counts["submissions_unauthorized"] += 1
            return
        e = pool = None
        with self.lock:
            if hashlib.sha256(tx).digest() in self.seen_tx:
                self.counts["submissions_ordered_already"] += 1
                return
            if len(self.pending_tx) >= MAX_JOBS:
                self.counts["submissions_dropped"] += 1
                return
            if not self.pending_tx:
                self.pending_since = time.monotonic()
            self.pending_tx.append(tx)
            self.submitted.setdefault(tx, time.monotonic())
            other = newest_other(self.hg, self.cfg.index)
            quiet = time.monotonic() - self.last_event_at > self.cfg.relay_stall_ms / 1000.0
            if other is not None and (quiet or not self.relay):
                e = self._create(other)
            elif self.relay and len(tx) <= POOL_TX_BYTES:
                # a chain runs: to every member, for whichever the chain names next
                pool = relay_message(self.cfg.index, held_vector(self.hg), -1, [], txs=[tx])
        if e is not None and self.relay:
            self._relay(e)              # starts a chain
        elif pool is not None:
            self.meter.send(self.pub_events, pool, "gossip", copies=self.cfg.peers - 1)
        self.kick.set()

    def _authorized(self, tx: bytes) -> bool:
        """With ``authority_keys``: whether the region a decision concerns signed it (the
        callers count a refused one; it is never ordered); without, every decision is."""
        if self.authorities is None:
            return True
        try:
            authorize(tx, self.k.base, self.authorities)
            return True
        except WireError:
            return False

    def busy(self) -> bool:
        """Gossip fast: transactions wait for their order, or a fork's evidence has not yet
        gone to every other peer."""
        with self.lock:
            return self._busy()

    def _busy(self) -> bool:
        if self.pending_tx or time.monotonic() < self.linger_until:
            return True
        self._expire_pool()
        if self.pool:
            return True
        if self.evidence.pending():
            return True
        old = time.monotonic() - IN_FLIGHT_S
        for h in [h for h, t in self.in_flight.items() if t < old]:
            del self.in_flight[h]   # never ordered (a forker's event): stop hurrying for it
        return bool(self.in_flight)

    def run(self, stop: threading.Event) -> None:
        """Gossip until stopped. push: every ``gossip_ms`` when idle, every
        ``busy_gossip_ms`` while a decision waits for its order, and at once when one is
        submitted. relay: the chain runs on the callbacks; here, fork evidence, the stall
        timer while busy, and anti-entropy push-syncs every ``gossip_ms`` when idle."""
        if self.relay:
            last_sync = [time.monotonic()]
            while not stop.is_set():
                if self._relay_step(stop, last_sync) is None:
                    stop.wait(0.01)             # it raised (counted): do not spin
            return
        while not stop.is_set():
            period = self.cfg.busy_gossip_ms if self.busy() else self.cfg.gossip_ms
            self.kick.wait(period / 1000.0)
            self.kick.clear()
            if not stop.is_set():
                self._gossip_step()

    @guarded("loop")
    def _gossip_step(self) -> None:
        self.gossip_once()

    @guarded("loop")
    def _relay_step(self, stop: threading.Event, last: list[float]) -> bool:
        """One turn of the relay run loop (``last``: when the last anti-entropy push-sync
        went out, updated here); True (None if it raised)."""
        last_sync = last[0]
        busy = self.busy()
        # anti-entropy: a push-sync to a random member every gossip_ms when idle, every
        # RELAY_SYNC_S while busy (repairs what loss took, at a small cost: the member
        # skips the events it holds without decoding them)
        sync_at = last_sync + (RELAY_SYNC_S if busy else self.cfg.gossip_ms / 1000.0)
        if not busy:
            self.kick.wait(max(0.0, sync_at - time.monotonic()))
            self.kick.clear()
        else:
            self._relay_evidence()
            # the stall timer, at least 3 answer times too (a loaded machine answers late)
            rp = self.relay_policy
            stall = rp.stall()
            wait = rp.retry_wait()
            retry_at = rp.retry_at(wait)
            own_at = self.pending_since + stall if self.pending_tx else float("inf")
            self.kick.wait(max(0.0, min(sync_at, self.last_event_at + stall, retry_at, own_at) - time.monotonic()))
            self.kick.clear()
            if not stop.is_set() and self.pending_tx and time.monotonic() >= self.pending_since + stall:
                # a decision waited a stall period for the chain to name this peer (it
                # passes this peer over while it seems silent): into an event now
                e = self._bridge(count="made_waiting")
                if e is not None:
                    self._relay(e)
            if not stop.is_set() and time.monotonic() >= retry_at:
                with self.lock:
                    payload = rp.resend_due(time.monotonic(), wait)
                    if payload is not None:
                        self.meter.send(self.pub_events, payload, "gossip", copies=self.cfg.peers - 1)
                        rp.resent(time.monotonic())
            if not stop.is_set() and time.monotonic() - self.last_event_at >= stall and self.busy():
                e = self._bridge()
                if e is not None:
                    self._relay(e)
        if not stop.is_set() and time.monotonic() >= sync_at:
            last[0] = time.monotonic()
            self.gossip_once()
        return True

    def _publish_order(self) -> None:
        """Publish the events ordered since the last call (an event of this peer's own can
        complete an order as well as one that came in)."""
        now = time.monotonic()
        before, self.order_published = self.order_published, len(self.hg.order)
        for pos in range(before, len(self.hg.order)):
            if self.in_flight.pop(self.hg.order[pos], None) is not None and not self.relay:
                self.linger_until = now + LINGER_S
            ev = self.hg.nodes[self.hg.order[pos]].ev
            for tx in ev.transactions:
                self.graph_txs.pop(tx, None)
                digest = hashlib.sha256(tx).digest()
                if digest in self.seen_tx:
                    continue  # the same decision submitted twice takes effect once
                self.seen_tx.add(digest)
                if len(self.ordered_at) < MAX_ORDERED_AT:
                    self.ordered_at[digest.hex()[:24]] = round(now, 6)
                t0 = self.submitted.pop(tx, None)
                if t0 is not None:
                    self.latency_ms.append((now - t0) * 1000.0)
                self.meter.send(self.pub_order, ordered_message(self.key, self.k.base, self.cfg.index, self.published, tx),
                           "ordered")
                self.published += 1
                kind = tx.split(b" ", 1)[0].decode(errors="replace")[:24]
                self.kinds[kind] = self.kinds.get(kind, 0) + 1
                self.chain.ordered(tx)

    @guarded("sth")
    def _on_sth(self, sample) -> None:
        self.log.on_sth(sample.payload.to_bytes())

    @guarded("store")
    def _on_store(self, sample) -> None:
        self.intake.on_store(sample.payload.to_bytes())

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

    def gossip_once(self) -> None:
        for j in push_targets(self.cfg.index, self.cfg.peers, self.cfg.fanout, self.rng):
            self._gossip_to(j)

    def _gossip_to(self, j: int) -> None:
        with self.lock:
            out = self.holdings.batch_for(self.hg, j, self.fork_twin)   # Byzantine: the other twin, to j only
            self.fork_twin = None
            out += self.evidence.for_member(j)             # forks seen, after their parents
            self.holdings.sent_to([j], out)
            if self.relay and not out and not self.buffer.waiting:
                return                      # relay anti-entropy: nothing to repair
            payload = self._sync_payload(out)
        self.meter.send(self.pubs[j], payload, "gossip")

    def results(self) -> dict:
        with self.lock:
            return {"peer": self.cfg.index, "events": len(self.hg.nodes), "rounds": self.hg.max_round,
                    "ordered_events": len(self.hg.order), "ordered_transactions": self.published,
                    "ordered_by_kind": dict(self.kinds), "ordered_at": dict(self.ordered_at),
                    "order": [h.hex() for h in self.hg.order], "consensus_latency_ms": self.latency_ms,
                    "forkers": sorted(self.hg.forkers),
                    # every message dropped for failing its schema, on any key, the DHT's
                    # RPCs included (a launcher sums these over every process kind)
                    "malformed": self.meter.malformed + self.dht.stats["malformed"],
                    "malformed_by_key": {**self.meter.malformed_by_key, "dht": self.dht.stats["malformed"]},
                    "callback_errors": sum(self.meter.callback_errors.values()) + self.dht.stats.get("callback_errors", 0),
                    "callback_errors_by_where": {**self.meter.callback_errors,
                                                 **({"dht": self.dht.stats.get("callback_errors", 0)}
                                                    if self.dht.stats.get("callback_errors", 0) else {})},
                    "gossip": self.cfg.gossip, "relay": dict(self.relay_policy.counts),
                    "members_gone": sorted(self.relay_policy.gone),
                    "audit": {**self.intake.counts, **self.log.counts, "chain_invalid": self.chain.invalid,
                              **self.counts, "reject_reasons": dict(self.intake.reject_reasons), **self.log.results(),
                              "record_delays_ms": list(self.intake.delays_ms)},
                    "chain": self.chain.results(),
                    "bytes_sent": dict(self.meter.bytes_sent), "cpu_s": round(time.process_time(), 3),
                    "dht": {**self.dht.stats, "records_held": len(self.dht.store), "routing_table": len(self.dht.table),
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


def main(cfg: PeerConfig) -> int:
    from hfgat.zconf import client_config, lean_runtime

    lean_runtime()
    die_with_parent()
    stop = install_stop_handlers()
    keys = Keys(cfg.run)
    with zenoh.open(client_config(list(cfg.connect))) as session:
        peer = LedgerPeer(cfg, session, keys)
        worker = threading.Thread(target=peer.work, args=(stop,), name="ledger-worker", daemon=True)
        worker.start()
        token = session.liveliness().declare_token(keys.alive("ledger", cfg.index))
        stopper = threading.Thread(target=lambda: (stop.wait(), peer.kick.set()), daemon=True)
        stopper.start()
        try:
            peer.run(stop)
        finally:
            stop.set()
            worker.join(DRAIN_S + 5.0)
            peer.intake.drop_queued()
            if cfg.out:
                Path(cfg.out).mkdir(parents=True, exist_ok=True)
                (Path(cfg.out) / f"ledger-{cfg.index}.json").write_text(json.dumps(peer.results()))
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
    if cfg.uav_keys:
        key_list_file(cfg.uav_keys, "uav_keys")
    public_keys(cfg.authority_keys, "authority_keys")


def cli(argv: list[str] | None = None) -> int:
    cfg = config_file_cli("ledger", "HF-GAT ledger peer", PeerConfig, argv, validate_config)
    return cfg if isinstance(cfg, int) else main(cfg)


if __name__ == "__main__":
    sys.exit(cli())
