"""Gossip policy of a ledger peer, relay and push (``PeerConfig.gossip``): whom to name
next, what to send a member, when to answer a name, the want budget, the timers, and the
buffer of events whose parents have not arrived.

relay: every new event goes to every member at once and names one member to make the
next event on top of it, so the events form one chain hopping across the members while
a decision waits for its order. A named member that does not answer is resent to, then
bridged by any busy peer's stall timer, and passed over for a while; a chain ends within
``peers`` hops of the last member that waited (the ``want`` budget).

push: Baird's push-sync: a peer sends a random member the events it lacks (judged from
the vector that member sent last), and the member makes an event on top of the sender's.

Pure: no network and no clock (callers pass the time and the random generator), as
``hashgraph.py`` is; ``ledger.gossiper`` sends what this decides.
"""

from __future__ import annotations

import random
from typing import Callable

from hfgat import ed25519
from hfgat.ledger_wire import MAX_BATCH, MAX_WANT, Event

from .hashgraph import Hashgraph, HashgraphError

MAX_WAITING = 2000
"""events whose parents have not arrived, buffered (``Buffer``)"""
FILL_ANCESTORS = 32
"""an event asked for goes with up to this many of its self-ancestors"""
IN_FLIGHT_S = 5.0
"""an event carrying transactions keeps its peer busy at most this long (one never
ordered, a forker's, stops hurrying the gossip then)"""
LINGER_S = 0.25
"""push: a peer goes on gossiping fast this long after its last waiting decision was
ordered: the others may not have ordered it yet, and they advance only on the events
pushed to them (idle peers push once every ``gossip_ms``). Not in relay, where the chain
runs on while any member still waits (the ``want`` budget of its messages)"""
RELAY_WANT_S = 0.005
"""relay: a peer missing parents asks the sender for them at most this often"""
RELAY_SYNC_S = 0.02
"""relay: the anti-entropy push-sync period while busy"""
RELAY_RETRY_S = 0.006
RELAY_RETRIES = 2
"""relay: a named event with no answer after RELAY_RETRY_S, or 3 times the running mean
of answer times if longer, is sent again, at most this often (a late answer makes a
resend a harmless duplicate; a fixed short timer resends too much on a loaded machine)"""
RELAY_ANSWER_CAP_S = 0.02
"""relay: one answer time counts at most this much in the running mean"""
RELAY_SILENT_S = 1.0
"""relay: a named member that let the chain stall is not named again for this long"""


# ------------------------------------------------------------ what a peer holds
def held(hg: Hashgraph, x, peers: int) -> bool:
    """A wire event this peer holds already (same creator, position and signature),
    recognised without decoding and hashing it: push gossip brings most events to a
    peer 2-3 times (a twin of a fork has another signature, so it is not taken for
    the event it forks)."""
    if not (isinstance(x, list) and len(x) == 7 and isinstance(x[0], int) and 0 <= x[0] < peers):
        return False
    h = hg.by_creator[x[0]].get(x[1]) if isinstance(x[1], int) else None
    node = hg.nodes.get(h) if h is not None else None
    return node is not None and node.ev.signature == x[6]


def held_vector(hg: Hashgraph) -> list[int]:
    """Per member, the last position of its chain this peer holds (positions are
    inserted in order, so it holds all before): what relay's anti-entropy needs to
    know of a peer, where push-sync states its head's ancestry (fewer)."""
    return [len(chain) - 1 for chain in hg.by_creator]


def fill(hg: Hashgraph, want: list[bytes]) -> list[Event]:
    """Events a peer asked for, each with up to FILL_ANCESTORS of its self-ancestors,
    parents first."""
    got: dict[bytes, Event] = {}
    for h in want:
        for _ in range(FILL_ANCESTORS):
            node = hg.nodes.get(h)
            if node is None or h in got:
                break
            got[h] = node.ev
            h = node.ev.self_parent
    return sorted(got.values(), key=lambda e: sum(hg.nodes[e.hash].last))


def newest_other(hg: Hashgraph, me: int) -> bytes | None:
    """The newest head of another member this peer holds (None before any): the
    other-parent of an event made without a name."""
    others = [h for c, h in enumerate(hg.heads) if c != me and h]
    return max(others, key=lambda h: (hg.nodes[h].ev.timestamp, h)) if others else None


# ------------------------------------------------------------ what the members hold
class Holdings:
    """What each member is known to hold (from its last message) and what this peer has
    sent it since; a lost message is repaired when the member's next vector arrives."""

    def __init__(self, me: int, peers: int) -> None:
        self.me, self.peers = me, peers
        self.sent = {j: [-1] * peers for j in range(peers)}

    def heard(self, j: int, last: list[int]) -> None:
        """Member ``j``'s vector, from a message it sent."""
        self.sent[j] = list(last)

    def relayed(self, hg: Hashgraph, events: list[Event], sender: int) -> None:
        """A relayed event went to every member at once: count it as theirs, so that
        anti-entropy does not send it again (a member that lost it asks for it, or shows
        the gap in its next vector, which replaces this guess)."""
        for e in events:
            if not hg.has(e.hash):
                continue
            for j, have in self.sent.items():
                if j != sender and j != self.me:
                    have[e.creator] = max(have[e.creator], e.seq)

    def sent_to(self, members, events: list[Event]) -> None:
        """This peer sent ``events`` to ``members``."""
        for j in members:
            have = self.sent[j]
            for e in events:
                have[e.creator] = max(have[e.creator], e.seq)

    def batch_for(self, hg: Hashgraph, j: int, twin: Event | None = None) -> list[Event]:
        """push: the events member ``j`` lacks, parents before children, at most
        MAX_BATCH (``twin``: a Byzantine peer's second event of a fork, for ``j`` only)."""
        have, out = self.sent[j], []
        for c in range(self.peers):
            chain = hg.by_creator[c]
            for s in range(have[c] + 1, len(chain)):   # seqs run 0, 1, ... without gaps
                h = chain.get(s)
                if h is not None:
                    out.append(hg.nodes[h].ev)
        if twin is not None:
            out.append(twin)
        out.sort(key=lambda e: sum(hg.nodes[e.hash].last) if e.hash in hg.nodes
                 else sum(hg.nodes[e.self_parent].last) + 1)  # parents before children
        return out[:MAX_BATCH]


def push_targets(me: int, peers: int, fanout: int, rng: random.Random) -> list[int]:
    """push: the members one gossip tick syncs to (random, distinct)."""
    others = [p for p in range(peers) if p != me]
    return rng.sample(others, min(fanout, len(others)))


# ------------------------------------------------------------ fork evidence
class Evidence:
    """Events of a fork that are not in this peer's chain of their creator (the chains
    only hold the first of two twins): sent once to every other peer, so that every
    honest peer learns of a fork however the gossip goes."""

    def __init__(self, me: int, peers: int) -> None:
        self.me, self.peers = me, peers
        self.events: list[Event] = []
        self.sent: dict[int, int] = {}
        """per member, how much of ``events`` it has been sent"""

    def for_member(self, j: int) -> list[Event]:
        """push: evidence not yet sent to ``j`` (at most MAX_WANT), counted as sent."""
        sent = self.sent.get(j, 0)
        out = self.events[sent:sent + MAX_WANT]
        self.sent[j] = min(len(self.events), sent + MAX_WANT)
        return out

    def for_all(self, members) -> list[Event]:
        """relay: evidence not yet sent to every member (one put reaches them all)."""
        sent = min(self.sent.get(j, 0) for j in members)
        out = self.events[sent:sent + MAX_WANT]
        if out:
            for j in members:
                self.sent[j] = sent + len(out)
        return out

    def pending(self) -> bool:
        """Some of it has not yet gone to every other peer."""
        return bool(self.events) and any(self.sent.get(j, 0) < len(self.events)
                                         for j in range(self.peers) if j != self.me)


# ------------------------------------------------------------ events waiting for parents
class Buffer:
    """Events whose parents have not arrived. An event goes in only once its signature
    verifies (it is not checked again when inserted): forged events with made-up parents
    would otherwise fill it, pushing out the true ones, and fill this peer's requests for
    missing parents with hashes nobody holds. No member holds more than MAX_WAITING /
    peers of it when it is full."""

    def __init__(self, peers: int) -> None:
        self.peers = peers
        self.waiting: list[Event] = []

    def insert(self, hg: Hashgraph, events: list[Event], inserted: Callable[[Event], None],
               refused: Callable[[], None], checked: bytes | None = None) -> None:
        """Insert what can be (parents first, whatever order they came in), buffer the
        rest; ``inserted`` is called for each event that went into the graph, ``refused``
        for each the graph refused or whose signature failed; ``checked``: the hash of an
        event whose signature was verified already."""
        verified = {e.hash for e in self.waiting}      # everything buffered was verified
        if checked is not None:
            verified.add(checked)
        queue = self.waiting + events
        self.waiting = []
        progress = True
        while queue and progress:
            progress = False
            rest = []
            for e in queue:
                if hg.has(e.hash):
                    continue
                try:
                    hg.insert(e, own=e.hash in verified)
                    progress = True
                    inserted(e)
                except HashgraphError as exc:
                    if "unknown parent" not in str(exc):
                        refused()
                    elif e.hash in verified or ed25519.verify(hg.keys[e.creator], e.signature, e.content()):
                        verified.add(e.hash)
                        rest.append(e)
                    else:
                        refused()     # forged: never buffered
            queue = rest
        if len(queue) > MAX_WAITING:
            cap, kept, per = MAX_WAITING // self.peers, [], [0] * self.peers
            for e in reversed(queue):        # the newest of each member
                if per[e.creator] < cap:
                    per[e.creator] += 1
                    kept.append(e)
            queue = kept[::-1]
        self.waiting = queue

    def missing(self, hg: Hashgraph) -> list[bytes]:
        """Parents of buffered events that this peer does not have (asked for in syncs:
        a fork's second branch is not in the senders' chains, so vectors cannot find it)."""
        out = []
        for e in self.waiting:
            for p in (e.self_parent, e.other_parent):
                if p and not hg.has(p) and p not in out:
                    out.append(p)
        return out[:MAX_WANT]


# ------------------------------------------------------------ relay
class Relay:
    """Relay's knowledge of the members (when each was named, heard from, went silent or
    away) and of its own chain (the named event awaiting an answer, the answer times,
    the want budget), and its choices."""

    def __init__(self, me: int, peers: int, stall_s: float, rng: random.Random, now: float) -> None:
        self.me, self.peers, self.stall_s, self.rng = me, peers, stall_s, rng
        self.named_at = [0.0] * peers
        """when each member was last named to make the next event (as heard)"""
        self.last_named = (-1, now)
        self.heard_at = [now] * peers
        """when an event of each member last came in"""
        self.silent_until = [0.0] * peers
        """a named member that did not answer is not named again before this"""
        self.gone: set[int] = set()
        """members whose liveliness token went away"""
        self.tell_silent: int | None = None
        """a member this peer passed over, for its next relay message to say so"""
        self.awaiting: tuple[bytes, bytes, float, int, int] | None = None
        """our last named event, its message, when it went out, how often resent, and
        the member it named"""
        self.answer_s = RELAY_RETRY_S / 3
        """a running mean of how long a named member takes to answer"""
        self.named_by: bytes | None = None
        """the event that named this peer, while its parents are still missing"""
        self.named_want = 0
        """the want budget of the message that named this peer (named_by)"""
        self.want_next: int | None = None
        """the want budget of this peer's next relay message, set when it answers a name
        (None: it makes the event because a decision waits here, the full budget)"""
        self.want_at = 0.0
        """when this peer last asked for missing parents"""
        self.counts = {"made_named": 0, "made_bridging": 0, "named_idle": 0, "named_superseded": 0,
                       "named_parents_missing": 0, "asked": 0, "resent": 0, "made_waiting": 0,
                       "pool_taken": 0, "silence_doubted": 0, "made_for_want": 0}

    def name_next(self, hg: Hashgraph, now: float) -> int:
        """A member to make the next event: at random among the half of the others least
        recently named or heard from (so the chain visits every member within a few hops,
        and not one that just made an event), passing over the silent ones, but never so
        many that fewer than a supermajority of the members are left: rounds advance
        only on events of a supermajority, so a chain among fewer orders nothing."""
        others = [j for j in range(self.peers) if j != self.me]
        # a member known to fork is not named either: an event that sees its fork sees
        # none of its events, so a hop through it counts for no round
        up = [j for j in others if j not in self.gone and j not in hg.forkers]
        silent = sorted((j for j in up if self.silent_until[j] > now), key=lambda j: -self.silent_until[j])
        passed = set(silent[:max(0, len(up) + 1 - hg.supermajority)])    # the most recently silent
        live = [j for j in up if j not in passed] or others
        self.rng.shuffle(live)
        live.sort(key=lambda j: max(self.named_at[j], self.heard_at[j]))
        return self.rng.choice(live[:max(1, len(others) // 2)])

    def named(self, j: int, now: float) -> None:
        """Member ``j`` was named (by this peer or, as heard, by another)."""
        self.named_at[j] = now
        self.last_named = (j, now)

    def name(self, hg: Hashgraph, now: float) -> tuple[int, int, int | None]:
        """For this peer's next relay message: (the member it names, its want budget, a
        member it says went silent or None)."""
        nxt = self.name_next(hg, now)
        self.named(nxt, now)
        # an event not made in answer to a name is made because a decision waits here
        want = self.peers if self.want_next is None else self.want_next
        self.want_next = None
        silent, self.tell_silent = self.tell_silent, None     # every peer passes it over
        return nxt, want, silent

    def should_answer(self, hg: Hashgraph, top: Event, busy: bool, want: int = 0) -> bool:
        """Named by ``top``: make the next event of the chain if a decision waits here
        (``busy``) or ``want`` (the naming message's budget: a member that still waits for
        an order named within the last ``want`` hops) and this peer has not moved on since
        (a second chain ends where it meets the first). The budget ends the chain within
        ``peers`` hops of the last waiting member's event, rather than letting it stall
        until that member's stall timer bridges it."""
        self.named_by = None
        head = hg.heads[self.me]
        if not busy and want <= 0:
            self.counts["named_idle"] += 1
        elif head is not None and hg.nodes[head].ev.timestamp > top.timestamp:
            self.counts["named_superseded"] += 1
        else:
            self.counts["made_named" if busy else "made_for_want"] += 1
            self.want_next = None if busy else want - 1
            return True
        return False

    def named_early(self, top: bytes, want: int) -> None:
        """Named by ``top``, whose parents were lost: answer once they come."""
        self.named_by, self.named_want = top, want
        self.counts["named_parents_missing"] += 1

    def inserted(self, e: Event, now: float) -> None:
        """An event of another member went into the graph."""
        self.heard_at[e.creator] = now
        aw = self.awaiting
        if aw is not None and e.other_parent == aw[0]:
            if aw[3] == 0 and e.creator == aw[4]:
                # how long the named member takes to answer (the resend waits 3x); not a
                # bridging peer's event, which comes after a stall and would feed the
                # timers their own delays back
                delay = min(now - aw[2], RELAY_ANSWER_CAP_S)
                self.answer_s += 0.1 * (delay - self.answer_s)
            self.awaiting = None    # the chain went on from our event

    def sent_named(self, h: bytes, payload: bytes, now: float) -> None:
        """This peer's event ``h`` went out naming ``last_named``; await the answer."""
        self.awaiting = (h, payload, now, 0, self.last_named[0])

    def told_silent(self, j: int, now: float) -> None:
        """Another peer bridged a stall and says member ``j`` let it stall."""
        if j == self.me:
            return
        if now - self.heard_at[j] > self.stall_s:
            self.silent_until[j] = now + RELAY_SILENT_S
        else:
            # an event of it came in a moment ago: the bridging peer was the slow one
            # (starved of a core, it had not yet taken in what the member sent)
            self.counts["silence_doubted"] += 1

    def bridging(self, now: float) -> None:
        """This peer bridges a stall: the member last named, if none of its events came
        since, is passed over, and the next relay message says so."""
        j, at = self.last_named
        if j >= 0 and j != self.me and self.heard_at[j] < at:
            self.silent_until[j] = now + RELAY_SILENT_S
            self.tell_silent = j

    def stall(self) -> float:
        """The stall timer: at least 3 answer times (a loaded machine answers late), times
        1 to 2 at random so that one peer and not all bridge a stall."""
        return max(self.stall_s, 3.0 * self.answer_s) * (1.0 + self.rng.random())

    def retry_wait(self) -> float:
        """How long a named event waits for its answer before it is sent again."""
        return max(RELAY_RETRY_S, 3.0 * self.answer_s)

    def retry_at(self, wait: float) -> float:
        """When the named event is due to be sent again (inf: never)."""
        aw = self.awaiting
        return aw[2] + wait if aw is not None and aw[3] < RELAY_RETRIES else float("inf")

    def resend_due(self, now: float, wait: float) -> bytes | None:
        """The message to send again, if its answer is overdue."""
        aw = self.awaiting
        if aw is not None and aw[3] < RELAY_RETRIES and now >= aw[2] + wait:
            return aw[1]
        return None

    def resent(self, now: float) -> None:
        aw = self.awaiting
        self.awaiting = (aw[0], aw[1], now, aw[3] + 1, aw[4])
        self.counts["resent"] += 1

    def ask_due(self, now: float) -> bool:
        """Whether to ask for missing parents now (at most every RELAY_WANT_S)."""
        if now - self.want_at > RELAY_WANT_S:
            self.want_at = now
            self.counts["asked"] += 1
            return True
        return False
