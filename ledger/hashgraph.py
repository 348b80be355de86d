"""Hashgraph consensus (Baird 2016, "The Swirlds hashgraph consensus algorithm"), the
pure algorithm without transport: signed events with self- and other-parent hashes,
rounds, witnesses, strongly seeing, fame by virtual voting with coin rounds, round
received, median consensus timestamp and a total order.

Ancestry is incremental: every event carries, per member, the highest sequence number of
that member's events among its ancestors (``last``), so "x is a descendant of y" is one
comparison for a member whose events form one chain.

Forks (a member signing two events with the same self-parent) follow Baird's
definitions, which depend only on an event's ancestry, never on what a peer happens to
know, so every peer decides alike: both twins are kept in the graph (honest events may
build on either); x *sees* y iff y is an ancestor of x and x's ancestry holds no fork by
y's creator; only unique famous witnesses take part in ordering. For a member known to
fork, every event records the head of that member's chain in its ancestry, or FORK when
its ancestry holds both branches.

Members are 0..n-1 with Ed25519 keys fixed per run.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field


from hfgat import ed25519
from hfgat.ledger_wire import Event

COIN_PERIOD = 10
FORK = b"fork"
"""marks an ancestry that holds a fork by a member"""


class HashgraphError(Exception):
    """An event that is refused (bad signature, unknown parents, forker)."""


@dataclass
class _Node:
    ev: Event
    last: list[int]
    round: int = 0
    witness: bool = False
    famous: bool | None = None
    votes: dict = field(default_factory=dict)
    round_received: int | None = None
    consensus_ts: int | None = None
    strong_prev: list | None = None
    """the previous round's witnesses this event strongly sees (witnesses only)"""
    fheads: dict = field(default_factory=dict)
    """for members known to fork when this event arrived: their chain head in its
    ancestry (a hash), FORK, or None (none of their events)"""


class Hashgraph:
    def __init__(self, public_keys: list[bytes]) -> None:
        self.keys = [bytes(k) for k in public_keys]
        self.n = len(public_keys)
        self.supermajority = 2 * self.n // 3 + 1          # more than 2n/3
        self.nodes: dict[bytes, _Node] = {}
        self.by_creator: list[dict[int, bytes]] = [dict() for _ in range(self.n)]
        self.heads: list[bytes | None] = [None] * self.n
        self.forkers: set[int] = set()
        self.twins: dict[tuple[int, int], list[bytes]] = {}
        """(member, seq) -> every event a forking member signed at that position"""
        self.witnesses: dict[int, list[bytes]] = {}
        self.order: list[bytes] = []
        self._unordered: dict[bytes, None] = {}
        """events not yet given a round received (insertion order), so ordering a round
        looks at those, not at the whole history"""
        self.max_round = 0
        self._decided_upto = -1
        self._fame_floor = 0

    # ------------------------------------------------------------ insertion
    def has(self, h: bytes) -> bool:
        return h in self.nodes

    def check(self, ev: Event, own: bool = False) -> None:
        """HashgraphError unless ``insert`` would take ev now: creator a member, parents
        in the graph, signature good (not checked when ``own``), next position in its
        creator's chain."""
        if not 0 <= ev.creator < self.n:
            raise HashgraphError(f"creator must be in [0, {self.n}) (got {ev.creator})")
        for p in (ev.self_parent, ev.other_parent):
            if p and p not in self.nodes:
                raise HashgraphError("unknown parent")  # before the signature: a buffered event is retried
        if not own and not ed25519.verify(self.keys[ev.creator], ev.signature, ev.content()):
            raise HashgraphError("bad signature")
        sp = self.nodes.get(ev.self_parent) if ev.self_parent else None
        if sp is not None and sp.ev.creator != ev.creator:
            raise HashgraphError("self-parent by another creator")
        expect = sp.ev.seq + 1 if sp else 0
        if ev.seq != expect:
            raise HashgraphError(f"sequence number {ev.seq}, expected {expect}")

    def insert(self, ev: Event, own: bool = False) -> None:
        """Add an event whose parents are in the graph. ``own``: this peer signed it just
        now (its signature is not checked again; every other event's is)."""
        if ev.hash in self.nodes:
            return
        self.check(ev, own)
        sp = self.nodes.get(ev.self_parent) if ev.self_parent else None
        c = ev.creator
        twin = self.by_creator[c].get(ev.seq)
        if twin is not None:
            # two events with one position in one member's chain: a fork (kept, see above)
            self.forkers.add(c)
            self.twins.setdefault((c, ev.seq), [twin]).append(ev.hash)
        last = list(sp.last) if sp else [-1] * self.n
        op = self.nodes.get(ev.other_parent) if ev.other_parent else None
        if op is not None:
            last = list(map(max, last, op.last))
        last[c] = max(last[c], ev.seq)
        node = _Node(ev, last)
        for f in self.forkers:
            h = self._combine(self._head_of(sp, f), self._head_of(op, f))
            node.fheads[f] = ev.hash if f == c and h is not FORK else h
        self.nodes[ev.hash] = node
        if twin is None:
            self.by_creator[c][ev.seq] = ev.hash
            if sp is None or self.heads[c] == ev.self_parent or self.heads[c] is None:
                self.heads[c] = ev.hash
        self._unordered[ev.hash] = None
        self._divide_round(node)
        self._decide_fame(node)
        self._find_order()

    # ------------------------------------------------------------ relations
    def _head_of(self, node: _Node | None, c: int):
        """The head of member c's chain in node's ancestry (a hash, FORK, or None)."""
        if node is None:
            return None
        if c in node.fheads:
            return node.fheads[c]
        s = node.last[c]
        # c was not known to fork when node arrived: its c-ancestors are one chain, the
        # one by_creator holds (a later twin cannot be an ancestor of an earlier event)
        return self.by_creator[c].get(s) if s >= 0 else None

    def _back(self, h: bytes, seq: int) -> bytes | None:
        """h's self-ancestor at position seq (walking its own chain)."""
        node = self.nodes[h]
        while node.ev.seq > seq:
            node = self.nodes[node.ev.self_parent]
        return node.ev.hash if node.ev.seq == seq else None

    def _combine(self, a, b):
        if a is FORK or b is FORK:
            return FORK
        if a is None or b is None or a == b:
            return a if b is None else b
        if self.nodes[a].ev.seq == self.nodes[b].ev.seq:
            return FORK
        if self.nodes[a].ev.seq < self.nodes[b].ev.seq:
            a, b = b, a
        return a if self._back(a, self.nodes[b].ev.seq) == b else FORK

    def is_ancestor(self, y: bytes, x: bytes) -> bool:
        """y is x or an ancestor of x."""
        ny, nx = self.nodes[y], self.nodes[x]
        c = ny.ev.creator
        if nx.last[c] < ny.ev.seq:
            return False
        if c not in self.forkers:
            return True
        h = self._head_of(nx, c)
        if h is None:
            return False
        if h is not FORK:
            return self._back(h, ny.ev.seq) == y
        # both branches below x: search x's ancestry (pruned where c's chain cannot reach y)
        stack, seen = [x], set()
        while stack:
            h = stack.pop()
            if h == y:
                return True
            if h in seen:
                continue
            seen.add(h)
            e = self.nodes[h]
            if e.last[c] < ny.ev.seq:
                continue
            stack.extend(p for p in (e.ev.self_parent, e.ev.other_parent) if p)
        return False

    def forked_below(self, x: bytes, c: int) -> bool:
        """x's ancestry holds a fork by member c."""
        return c in self.forkers and self._head_of(self.nodes[x], c) is FORK

    def sees(self, x: bytes, y: bytes) -> bool:
        return not self.forked_below(x, self.nodes[y].ev.creator) and self.is_ancestor(y, x)

    def strongly_sees(self, x: bytes, y: bytes) -> bool:
        """x sees events by more than 2n/3 members that each see y: for each member c, the
        latest event of c that x sees is a descendant of y iff some event of c between y
        and x is (ancestry is monotone along c's chain)."""
        ny, nx = self.nodes[y], self.nodes[x]
        if self.forked_below(x, ny.ev.creator):
            return False
        count = 0
        for c in range(self.n):
            if c in self.forkers:
                h = self._head_of(nx, c)
                if h is None or h is FORK:
                    continue
            else:
                s = nx.last[c]
                if s < 0:
                    continue
                h = self.by_creator[c][s]
            if self.sees(h, y):
                count += 1
        return count >= self.supermajority

    def _strongly_seen(self, x: bytes, ws: list[bytes]) -> list[bytes]:
        """The events of ``ws`` that x strongly sees. For a member c that has not forked,
        "the latest event of c below x sees y" is one comparison in that event's ancestry
        vector (when y's creator has not forked either), so x's latest ancestors are
        looked up once for all of ws (this runs for every insertion; strongly_sees per
        pair cost a third of an insertion's CPU); forkers' chains take the general path."""
        nx = self.nodes[x]
        rows = [self.nodes[self.by_creator[c][s]].last for c, s in enumerate(nx.last)
                if s >= 0 and c not in self.forkers]
        out = []
        for w in ws:
            ev = self.nodes[w].ev
            yc, ys = ev.creator, ev.seq
            if yc in self.forkers:
                if self.strongly_sees(x, w):
                    out.append(w)
                continue
            count = len([r for r in rows if r[yc] >= ys])
            for f in self.forkers:
                h = self._head_of(nx, f)
                if h is not None and h is not FORK and self.sees(h, w):
                    count += 1
            if count >= self.supermajority:
                out.append(w)
        return out

    # ------------------------------------------------------------ rounds and fame
    def _divide_round(self, node: _Node) -> None:
        ev = node.ev
        parents = [self.nodes[p] for p in (ev.self_parent, ev.other_parent) if p]
        r = max((p.round for p in parents), default=0)
        h = ev.hash
        strong = self._strongly_seen(h, self.witnesses.get(r, []))
        if parents and len(strong) >= self.supermajority:
            r += 1
            node.strong_prev = strong
        node.round = r
        sp = self.nodes.get(ev.self_parent) if ev.self_parent else None
        node.witness = sp is None or r > sp.round
        if node.witness:
            self.witnesses.setdefault(r, []).append(h)
        self.max_round = max(self.max_round, r)

    def _strongly_seen_prev(self, x: bytes, nx: _Node) -> list[bytes]:
        """The witnesses of the round before x's that x strongly sees. Fixed once x is
        in the graph: a witness that arrives later is no ancestor of x, so x cannot
        strongly see it."""
        if nx.strong_prev is None:
            nx.strong_prev = self._strongly_seen(x, self.witnesses.get(nx.round - 1, []))
        return nx.strong_prev

    def _vote(self, x: bytes, nx: _Node, y: bytes, ny: _Node) -> None:
        """Witness x's virtual vote on the fame of witness y (an earlier round); decides
        y's fame when x collects a supermajority in a normal round."""
        d = nx.round - ny.round
        if d == 1:
            nx.votes[y] = self.sees(x, y)
            return
        s = self._strongly_seen_prev(x, nx)
        yes = sum(1 for w in s if self.nodes[w].votes.get(y, False))
        no = len(s) - yes
        v = yes >= no
        t = max(yes, no)
        if d % COIN_PERIOD:
            nx.votes[y] = v
            if t >= self.supermajority:
                ny.famous = v
        else:
            nx.votes[y] = v if t >= self.supermajority else bool(nx.ev.signature[len(nx.ev.signature) // 2] & 1)

    def _decide_fame(self, node: _Node) -> None:
        """Virtual voting, incrementally: a vote depends only on the voter's ancestry, so
        each witness votes once, when it arrives, on every undecided witness of the
        rounds before it; a witness arriving after later rounds already have witnesses
        is voted on by those, round by round, at once. (Recomputing every vote on every
        insertion, as a direct reading of the report does, cost 40 % of a peer's CPU.)"""
        if not node.witness:
            return
        x = node.ev.hash
        for r in range(self._fame_floor, node.round):
            for y in self.witnesses.get(r, []):
                ny = self.nodes[y]
                if ny.famous is None:
                    self._vote(x, node, y, ny)
        if node.round >= self._fame_floor:
            for rx in range(node.round + 1, self.max_round + 1):
                for w in self.witnesses.get(rx, []):
                    if node.famous is not None:
                        break
                    self._vote(w, self.nodes[w], x, node)
        # rounds whose witnesses are all decided need no more voting; the floor follows the
        # ordering (a witness arriving later for a round already ordered cannot be famous,
        # Baird 2016, and no longer matters)
        floor = self._fame_floor
        while floor in self.witnesses and all(self.nodes[w].famous is not None for w in self.witnesses[floor]) \
                and floor + 1 < self.max_round:
            floor += 1
        self._fame_floor = floor

    def _round_decided(self, r: int) -> bool:
        ws = self.witnesses.get(r)
        return bool(ws) and all(self.nodes[w].famous is not None for w in ws) and r < self.max_round

    def _find_order(self) -> None:
        r = self._decided_upto + 1
        while self._round_decided(r):
            famous_all = [w for w in self.witnesses[r] if self.nodes[w].famous]
            # the unique famous witnesses: a creator with two famous witnesses (a fork)
            # contributes none
            per = {}
            for w in famous_all:
                per.setdefault(self.nodes[w].ev.creator, []).append(w)
            famous = [ws[0] for ws in per.values() if len(ws) == 1]
            fresh = []
            for h in list(self._unordered):
                # an event of a later round is no ancestor of round r's witnesses (rounds
                # never fall along ancestry), so it cannot be received in r
                if self.nodes[h].round > r:
                    continue
                times = self._received_times(h, famous) if famous else None
                if times is not None:
                    times.sort()
                    node = self.nodes[h]
                    node.round_received = r
                    node.consensus_ts = times[len(times) // 2] if len(times) % 2 else times[len(times) // 2 - 1]
                    fresh.append(h)
            # whitening: XOR of the famous witnesses' signatures, taken in a peer-independent
            # order (as integers: the same order as the XORed bytes, big-endian)
            whiten = int.from_bytes(hashlib.sha256(b"".join(self.nodes[w].ev.signature for w in
                                    sorted(famous, key=lambda w: self.nodes[w].ev.creator))).digest(), "big")
            fresh.sort(key=lambda h: (self.nodes[h].consensus_ts,
                                      int.from_bytes(self.nodes[h].ev.signature[:32], "big") ^ whiten, h))
            self.order.extend(fresh)
            for h in fresh:
                del self._unordered[h]
            self._decided_upto = r
            r += 1

    def _received_times(self, h: bytes, famous: list[bytes]) -> list[int] | None:
        """If h is an ancestor of every famous witness: per famous witness w, the
        timestamp of the earliest self-ancestor of w that has h as ancestor (found by galloping
        and bisection along w's chain, or by walking it back for a forker's witness:
        ancestry only grows along it); else None."""
        nodes, ny = self.nodes, self.nodes[h]
        hc, hs = ny.ev.creator, ny.ev.seq
        if self.forkers:
            def below(e: bytes) -> bool:
                return self.is_ancestor(h, e)
        else:
            def below(e: bytes) -> bool:       # without forks, one comparison
                return nodes[e].last[hc] >= hs
        if not all(below(w) for w in famous):
            return None
        times = []
        for w in famous:
            ev = nodes[w].ev
            if ev.creator in self.forkers:
                # by_creator holds one branch, maybe not w's: walk w's own chain back while
                # h stays below (h is recent, so this is a few steps; building w's whole
                # chain each time cost O(its length) per event and round)
                cur = w
                while True:
                    sp = nodes[cur].ev.self_parent
                    if not sp or not below(sp):
                        break
                    cur = sp
                times.append(nodes[cur].ev.timestamp)
                continue
            chain = self.by_creator[ev.creator]   # seq -> hash: indexed like the list
            # galloping back from w, then bisection: h is recent, so the answer is a few
            # events below w (bisecting w's whole chain took ~12 probes an event, a fifth
            # of an insertion's graph work)
            hi, step = ev.seq, 1
            while hi - step >= 0 and below(chain[hi - step]):
                hi -= step
                step *= 2
            lo = max(hi - step + 1, 0)
            while lo < hi:
                mid = (lo + hi) // 2
                if below(chain[mid]):
                    hi = mid
                else:
                    lo = mid + 1
            times.append(nodes[chain[lo]].ev.timestamp)
        return times

    def ordered_transactions(self) -> list[bytes]:
        return [t for h in self.order for t in self.nodes[h].ev.transactions]
