"""A ledger peer's gossip over Zenoh: the events it makes and takes in, and the messages
that carry them, as ``ledger.gossip`` decides (relay or push, ``PeerConfig.gossip``).

Relay messages go to every member with one put on ``ledger/events`` (the router fans
them out); push-syncs, answers to requests for missing parents and anti-entropy go to
one member on ``ledger/sync/<j>``. A decision submitted on ``ledger/submit/<i>`` goes
into an event of this peer. Lost messages are harmless: a missing parent is asked for, a
lost name is bridged by the stall timer, push-syncs resend what a member still lacks,
and an event whose parents have not arrived waits in the buffer.
"""

from __future__ import annotations

import random
import threading
import time

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from hfgat.errors import WireError
from hfgat.ledger_wire import (POOL_TX_BYTES, Event, RelayMessage, SyncMessage, check_decision, decode_event, encode_event,
                               make_event)

from .gossip import (IN_FLIGHT_S, LINGER_S, RELAY_SYNC_S, Buffer, Evidence, Holdings, Relay, fill, held, held_vector,
                     newest_other, push_targets)
from .hashgraph import Hashgraph, HashgraphError
from .meter import Meter
from .ordered import OrderedOutput
from .pool import SubmissionPool


class Gossiper:
    def __init__(self, cfg, key: Ed25519PrivateKey, hg: Hashgraph, lock: threading.Lock, meter: Meter,
                 pool: SubmissionPool, ordered: OrderedOutput, pubs: dict, pub_events) -> None:
        """``cfg``: the peer's ``ledger.peer.PeerConfig``; ``pubs``: a publisher on each other
        member's ``ledger/sync/<j>``; ``pub_events``: the one on ``ledger/events`` (relay)."""
        self.cfg, self.me, self.peers, self.key, self.hg, self.lock = cfg, cfg.index, cfg.peers, key, hg, lock
        self.meter, self.pool, self.ordered, self.pubs, self.pub_events = meter, pool, ordered, pubs, pub_events
        self.relaying = cfg.gossip == "relay"
        self.rng = random.Random(f"{cfg.seed}/{cfg.index}")
        now = time.monotonic()
        self.relay = Relay(cfg.index, cfg.peers, cfg.relay_stall_ms / 1000.0, self.rng, now)
        self.holdings = Holdings(cfg.index, cfg.peers)
        self.buffer = Buffer(cfg.peers)
        self.evidence = Evidence(cfg.index, cfg.peers)
        self.fork_twin: Event | None = None
        """Byzantine: the second event of a fork, for one other peer"""
        self.in_flight: dict[bytes, float] = {}
        """events carrying transactions not yet ordered, and when they came (while any
        younger than IN_FLIGHT_S, gossip is fast)"""
        self.last_event_at = now
        """when an event last came in or was made here (relay: the stall timer)"""
        self.linger_until = 0.0
        self.kick = threading.Event()
        """set to wake the run loop at once (a submission, a fork, stopping)"""

    # ------------------------------------------------------------ events
    def _make(self, other: bytes | None, exclude: tuple[bytes, ...] = ()) -> Event:
        """This peer's next event, signed, carrying the waiting transactions, its own and
        pooled ones (``exclude``: those of the event it answers, not yet in the graph).
        The event is not yet in the graph: ``_adopt`` puts it there."""
        head = self.hg.heads[self.me]
        seq = self.hg.nodes[head].ev.seq + 1 if head else 0
        txs, pooled = self.pool.for_event(exclude)
        self.relay.counts["pool_taken"] += pooled
        e = make_event(self.key, self.me, seq, head or b"", other or b"", time.time_ns(), txs)
        if self.cfg.behaviour == "fork" and seq % 5 == 4 and self.fork_twin is None:
            # Byzantine: sign a second event on the same self-parent, for one other peer
            self.fork_twin = make_event(self.key, self.me, seq, head or b"", other or b"", time.time_ns() + 1,
                                        (b"twin",))
        return e

    def _adopt(self, e: Event) -> None:
        self.hg.insert(e, own=True)
        self.pool.took(e)
        now = time.monotonic()
        if e.transactions:
            self.in_flight[e.hash] = now
        self.last_event_at = now
        self.publish_order()

    def create(self, other: bytes | None) -> Event:
        """Make this peer's next event (other-parent ``other``) and put it in the graph."""
        e = self._make(other)
        self._adopt(e)
        return e

    def _insert_all(self, events: list[Event], checked: bytes | None = None) -> None:
        """Insert what can be, buffer the rest (``Buffer.insert``)."""
        self.buffer.insert(self.hg, events, self._inserted, lambda: self.meter.count_malformed("events_refused"), checked)

    def _inserted(self, e: Event) -> None:
        """An event of another member went into the graph."""
        self.pool.took(e)
        self.last_event_at = now = time.monotonic()
        self.relay.inserted(e, now)
        if e.transactions:
            if not self.in_flight and not self.pool.pending:
                self.kick.set()         # busy from now: gossip at once, not after the idle period
            self.in_flight[e.hash] = time.monotonic()
        if self.hg.by_creator[e.creator].get(e.seq) != e.hash:
            self.evidence.events.append(e)     # the second twin of a fork
            self.kick.set()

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

    def publish_order(self) -> None:
        """Publish the events ordered since the last call (an event of this peer's own can
        complete an order as well as one that came in)."""
        now = time.monotonic()
        for h in self.ordered.publish(self.hg, now):
            if self.in_flight.pop(h, None) is not None and not self.relaying:
                self.linger_until = now + LINGER_S

    # ------------------------------------------------------------ receiving
    def on_sync(self, raw: bytes) -> None:
        """A push-sync, an answer to a request, or anti-entropy from another member."""
        try:
            sender, last, head, wire, want = SyncMessage.parse(raw, self.peers)
            events = [decode_event(x, self.peers) for x in wire if not held(self.hg, x, self.peers)]
        except WireError:
            return self.meter.malformed_message("sync")
        with self.lock:
            self._insert_all(events)
            self.holdings.heard(sender, last)
            e = None
            rp = self.relay
            if not self.relaying and head is not None and self.hg.has(head):
                self.create(head)      # push-sync: the receiver makes the next event
            elif rp.named_by is not None and self.hg.has(rp.named_by):
                if self._should_answer(self.hg.nodes[rp.named_by].ev, rp.named_want):
                    e = self.create(rp.named_by)
            self.publish_order()
            asked = fill(self.hg, want)
        if asked and sender != self.me:
            self.meter.send(self.pubs[sender], self._sync_payload(asked), "gossip")
        if e is not None:
            self.relay_out(e)

    def on_relay(self, raw: bytes) -> None:
        """A relayed event (or fork evidence) from another member; if it names this
        peer and a decision waits, the next event of the chain. The next event goes out
        before the named one is inserted: inserting (rounds, fame, order) is off the
        chain's critical path once the named event's signature and parents are checked."""
        try:
            sender, last, named, wire, want, pooled, silent = RelayMessage.parse(raw, self.peers)
            fresh = [(x, decode_event(x, self.peers)) for x in wire if not held(self.hg, x, self.peers)]
            events = [e for _, e in fresh]
            if fresh and fresh[-1][0] is wire[-1]:
                top = fresh[-1][1]      # the named event, last: decoded (and hashed) once
            else:
                top = decode_event(wire[-1], self.peers) if wire else None
        except WireError:
            return self.meter.malformed_message("events")
        if sender == self.me:
            return                      # our own put, delivered to our own subscriber
        ask = None
        with self.lock:
            now = time.monotonic()
            checked = nxt = None
            if named == self.me and top is not None and events and events[-1].hash == top.hash \
                    and self._insertable(top):
                checked = top.hash
                if self._should_answer(top, want):
                    nxt = self._make(top.hash, top.transactions)
                    self._put_relay(nxt, self._relay_payload(nxt, top))
            self._insert_all(events, checked)
            self.holdings.heard(sender, last)      # what it held when it sent this
            self.holdings.relayed(self.hg, events, sender)
            rp = self.relay
            if named >= 0:
                rp.named(named, now)
            for t in pooled:
                self.pool.offer(t, now, self.ordered.seen_tx)
            if silent is not None:
                rp.told_silent(silent, now)
            if nxt is not None:
                self._adopt(nxt)
                self._send_twin()
            elif named == self.me and top is not None and checked is None:
                if self.hg.has(top.hash):
                    if self._should_answer(top, want):     # held already (came in a repair)
                        e = self.create(top.hash)
                        self._put_relay(e, self._relay_payload(e))
                        self._send_twin()
                else:
                    rp.named_early(top.hash, want)    # its parents were lost: answer once they come
            if self.buffer.waiting and rp.ask_due(now):
                ask = self._sync_payload([])    # what we hold, and the parents we want
            self.publish_order()
        if ask:
            self.meter.send(self.pubs[sender], ask, "gossip")

    def on_submit(self, raw: bytes) -> None:
        """A decision to order: into an event of this peer at once (its other-parent the
        newest event of another member this peer holds), which the fast gossip then
        carries; waiting for the next sync to arrive would cost up to the others' idle
        period. Relay, while a chain runs: into this peer's next event of the chain (it is
        named within a few hops; an event made now would only join the chain then, as that
        event's self-parent), and small ones to every member, for whichever the chain
        names next (``ledger.pool``)."""
        try:
            tx = check_decision(raw)
        except WireError:
            return self.meter.malformed_message("submit")
        if not self.pool.authorized(tx):
            with self.lock:
                self.pool.counts["submissions_unauthorized"] += 1
            return
        e = pool = None
        with self.lock:
            if not self.pool.submit(tx, self.ordered.seen_tx(tx)):
                return
            other = newest_other(self.hg, self.me)
            quiet = time.monotonic() - self.last_event_at > self.cfg.relay_stall_ms / 1000.0
            if other is not None and (quiet or not self.relaying):
                e = self.create(other)
            elif self.relaying and len(tx) <= POOL_TX_BYTES:
                # a chain runs: to every member, for whichever the chain names next
                pool = RelayMessage(self.me, held_vector(self.hg), -1, [], txs=[tx]).to_bytes()
        if e is not None and self.relaying:
            self.relay_out(e)              # starts a chain
        elif pool is not None:
            self.meter.send(self.pub_events, pool, "gossip", copies=self.peers - 1)
        self.kick.set()

    def member_alive(self, j: int, alive: bool) -> None:
        """Member ``j``'s liveliness token came or went: a gone member is not named."""
        with self.lock:
            if alive:
                self.relay.gone.discard(j)
            else:
                self.relay.gone.add(j)

    # ------------------------------------------------------------ relay
    def _should_answer(self, top: Event, want: int = 0) -> bool:
        """Named by ``top``: whether to make the next event of the chain (``Relay.should_answer``)."""
        return self.relay.should_answer(self.hg, top, self._busy(), want)

    def _relay_payload(self, e: Event, top: Event | None = None) -> bytes:
        """The relay message of this peer's new event ``e``, naming the next event's maker,
        with what this peer holds (``top``: the event ``e`` answers, when neither is in
        the graph yet)."""
        nxt, want, silent = self.relay.name(self.hg, time.monotonic())
        last = held_vector(self.hg)
        last[e.creator] = max(last[e.creator], e.seq)
        if top is not None:
            last[top.creator] = max(last[top.creator], top.seq)
        self.holdings.sent_to(self.pubs, [e])     # sent to all (a loss shows in the member's next vector)
        return RelayMessage(self.me, last, nxt, [encode_event(e)], want=want, silent=silent).to_bytes()

    def relay_out(self, e: Event) -> None:
        """Push a new event of this peer to every member (one put; the router sends a copy
        to each), naming the next event's maker; a forker's twin goes to one peer."""
        with self.lock:
            self._put_relay(e, self._relay_payload(e))
        self._send_twin()

    def _put_relay(self, e: Event, payload: bytes) -> None:
        """Send a relay message and wait for the named member's answer (an event on top of
        ``e``): the run loop sends it again if none comes in time (the put or its delivery
        was lost), before the others' stall timers bridge the chain."""
        self.meter.send(self.pub_events, payload, "gossip", copies=self.peers - 1)
        self.relay.sent_named(e.hash, payload, time.monotonic())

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
            payload = RelayMessage(self.me, held_vector(self.hg), -1, [encode_event(e) for e in out]).to_bytes()
        self.meter.send(self.pub_events, payload, "gossip", copies=self.peers - 1)

    def _bridge(self, count: str = "made_bridging") -> Event | None:
        """Relay: busy and no event heard for a while (the named member is gone or its
        name was lost), or a decision here waited as long: make an event, other-parent
        the newest event of another member."""
        with self.lock:
            now = time.monotonic()
            if count == "made_bridging":
                self.relay.bridging(now)     # named, and no event of it since
            other = newest_other(self.hg, self.me)
            if other is None:
                return None
            self.relay.counts[count] += 1
            return self.create(other)

    def relay_step(self, stop: threading.Event, last: list[float]) -> bool:
        """One turn of the relay run loop: fork evidence, the resend and stall timers while
        busy, and anti-entropy (``last``: when the last anti-entropy push-sync went out,
        updated here); True."""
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
            rp, pool = self.relay, self.pool
            stall = rp.stall()
            wait = rp.retry_wait()
            retry_at = rp.retry_at(wait)
            own_at = pool.pending_since + stall if pool.pending else float("inf")
            self.kick.wait(max(0.0, min(sync_at, self.last_event_at + stall, retry_at, own_at) - time.monotonic()))
            self.kick.clear()
            if not stop.is_set() and pool.pending and time.monotonic() >= pool.pending_since + stall:
                # a decision waited a stall period for the chain to name this peer (it
                # passes this peer over while it seems silent): into an event now
                e = self._bridge(count="made_waiting")
                if e is not None:
                    self.relay_out(e)
            if not stop.is_set() and time.monotonic() >= retry_at:
                with self.lock:
                    payload = rp.resend_due(time.monotonic(), wait)
                    if payload is not None:
                        self.meter.send(self.pub_events, payload, "gossip", copies=self.peers - 1)
                        rp.resent(time.monotonic())
            if not stop.is_set() and time.monotonic() - self.last_event_at >= stall and self.busy():
                e = self._bridge()
                if e is not None:
                    self.relay_out(e)
        if not stop.is_set() and time.monotonic() >= sync_at:
            last[0] = time.monotonic()
            self.gossip_once()
        return True

    # ------------------------------------------------------------ push
    def busy(self) -> bool:
        """Gossip fast: transactions wait for their order, or a fork's evidence has not yet
        gone to every other peer."""
        with self.lock:
            return self._busy()

    def _busy(self) -> bool:
        if self.pool.pending or time.monotonic() < self.linger_until:
            return True
        if self.pool.any_pooled():
            return True
        if self.evidence.pending():
            return True
        old = time.monotonic() - IN_FLIGHT_S
        for h in [h for h, t in self.in_flight.items() if t < old]:
            del self.in_flight[h]   # never ordered (a forker's event): stop hurrying for it
        return bool(self.in_flight)

    def gossip_once(self) -> None:
        """Push-syncs to ``fanout`` random members (relay: anti-entropy)."""
        for j in push_targets(self.me, self.peers, self.cfg.fanout, self.rng):
            self._gossip_to(j)

    def _gossip_to(self, j: int) -> None:
        with self.lock:
            out = self.holdings.batch_for(self.hg, j, self.fork_twin)   # Byzantine: the other twin, to j only
            self.fork_twin = None
            out += self.evidence.for_member(j)             # forks seen, after their parents
            self.holdings.sent_to([j], out)
            if self.relaying and not out and not self.buffer.waiting:
                return                      # relay anti-entropy: nothing to repair
            payload = self._sync_payload(out)
        self.meter.send(self.pubs[j], payload, "gossip")

    def _sync_payload(self, events: list[Event]) -> bytes:
        head = self.hg.heads[self.me]
        if self.relaying:
            last = held_vector(self.hg)
        else:
            last = self.hg.nodes[head].last if head else [-1] * self.peers
        return SyncMessage(self.me, last, head, [encode_event(e) for e in events], self.buffer.missing(self.hg)).to_bytes()
