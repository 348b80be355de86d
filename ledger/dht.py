"""A Kademlia DHT node over the network (Zenoh queries), our own.

Every node answers RPCs on ``hfgat/<run>/dht/<node id hex>`` (``Keys.dht``) (a Zenoh queryable); a
caller sends one query per RPC with its own timeout in milliseconds, and a node that
does not answer in time counts as gone for that lookup (and leaves the caller's routing
table). Queries to the alpha nodes of a lookup round go out together, so a round costs
one round trip, not alpha of them.

RPCs (msgpack): ``ping``, ``find_node``, ``find_value``, ``store``. A request carries the
caller's Ed25519 public key and its signature over the request; the node id is
SHA-256 of that key (``ledger.kademlia.node_id``), so nobody picks where they sit and a
forged request is dropped (and counted). Values are the signed mutable records of
``hfgat.records`` (BEP 44 style), validated on put (signature, key, sequence number,
compare-and-swap) and again by the reader on get.

In a network smaller than k every node is a replica of every key: a store then goes out
as one query on every node's key, which the router fans out (the record crosses the
storing node's link once, not once per replica; replies come back from each node's own
key).

Every request and reply is checked against its schema (``hfgat.dht_wire``: ``Request``,
``Call``, ``Reply``; records ``record_from_wire``: types, 32-byte keys and targets, bounded
sizes, sequence numbers below 2**63) before any of it is used: a request that fails is
dropped without a reply and counted (``stats["malformed"]``), a reply that fails counts
as no answer (and in ``malformed`` too); a well-formed record whose signature does not
verify is refused by the replica and counted (``records_forged``, besides
``puts_rejected``). Nothing raises out of the queryable's callback (an unexpected
exception is counted in ``callback_errors``).

Reads are quorum reads: the ``read_quorum`` closest replicas that hold or should hold the
key are asked together; the newest valid record wins, and replicas that returned
nothing or an older one are sent the newest (read-repair). Every node republishes what
it holds to the current k closest every ``republish_s`` (records survive churn).
"""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from hfgat.dht_wire import MAX_STORE_BATCH, Call, Reply, Request, record_from_wire, record_to_wire
from hfgat.errors import WireError
from hfgat.identity import public_bytes
from hfgat.keys import Keys
from hfgat.records import ForgedRecord, Record, RecordError, accept_put, validate_get

from .kademlia import ALPHA, K, RoutingTable, node_id


class DHTError(Exception):
    """A DHT operation that could not be completed (the message says why)."""


def id_hex(nid: int) -> str:
    return f"{nid:064x}"


def _size(r: Record) -> int:
    return len(r.value) + len(r.salt) + 128


@dataclass(frozen=True)
class DHTParams:
    k: int = K
    """bucket size and replication: a record is stored on the k closest nodes"""
    alpha: int = ALPHA
    """parallel queries per lookup round"""
    rpc_timeout_ms: float = 150.0
    """how long one RPC may take before its node counts as gone for this operation"""
    read_quorum: int = 3
    """replicas asked on a get (the newest valid record among them wins)"""
    republish_s: float = 60.0
    """period of re-storing held records to the current k closest"""
    small_network_s: float = 10.0
    """how long a lookup that found fewer than k live nodes counts: the whole network is
    then one replica set (every node is among any key's k closest), and a put goes to
    the live nodes the table holds without a lookup of its own (0: always look up)"""
    max_stored_bytes: int = 256 << 20
    """a node keeps records of at most this many bytes in all: past it, a record under a
    new key is refused (``store_full``; a newer record under a held key still replaces
    it). Anyone may store a record under their own key, so without a bound a flood of
    valid records would exhaust the node's memory"""


class DHTNode:
    """One DHT node on one Zenoh session. Thread-safe; client calls (``put``, ``get``,
    ``lookup``) block, so call them from a worker thread, never from a Zenoh callback."""

    def __init__(self, session, keys: Keys, key: Ed25519PrivateKey, params: DHTParams = DHTParams()) -> None:
        self.s, self.keys, self.key, self.p = session, keys, key, params
        self.pub = public_bytes(key)
        self.id = node_id(self.pub)
        self.table = RoutingTable(self.id, params.k)
        self.store: dict[bytes, Record] = {}
        self.lock = threading.Lock()
        self.stats = {"rpc_in": 0, "rpc_out": 0, "rpc_timeouts": 0, "malformed": 0, "forged": 0,
                      "puts_rejected": 0, "gets_rejected": 0, "read_repairs": 0, "republished": 0,
                      "bytes_out": 0, "puts_without_lookup": 0, "stores_to_all": 0,
                      "records_forged": 0, "malformed_replies": 0, "callback_errors": 0, "store_full": 0}
        self.stored_bytes = 0
        """the bytes of the records in ``store`` (values and salts)"""
        self.lookup_rounds: list[int] = []
        self.known: set[int] = set()
        """every node id ever heard from (sizes the read quorum in a small network)"""
        self._last_republish = time.monotonic()
        self._small_network: tuple[float, frozenset[int]] | None = None
        """(when, who) of the last lookup that found fewer than k live nodes"""
        self.key_expr = keys.dht(id_hex(self.id))
        self.queryable = session.declare_queryable(self.key_expr, self._on_query)

    # ------------------------------------------------------------ server side
    def _on_query(self, query) -> None:
        try:
            self._answer(query)
        except Exception as exc:    # a bug, not bad input (that is counted as malformed)
            with self.lock:
                self.stats["callback_errors"] += 1
                n = self.stats["callback_errors"]
            if n <= 3:
                print(f"dht {id_hex(self.id)[:8]}: unexpected {type(exc).__name__}: {str(exc)[:200]}", file=sys.stderr)

    def _answer(self, query) -> None:
        try:
            raw = query.payload.to_bytes() if query.payload is not None else b""
            req = Request.parse(raw)
            if not req.authentic():
                with self.lock:
                    self.stats["forged"] += 1
                return
            call = Call.parse(req.body)
        except WireError:
            with self.lock:
                self.stats["malformed"] += 1
            return
        caller = node_id(req.pub)
        with self.lock:
            self.stats["rpc_in"] += 1
            self._met(caller)
            reply = self._serve(call, caller)
        data = reply.to_bytes()
        query.reply(self.key_expr, data)    # its own key: a query to every node tells replies apart by it
        with self.lock:
            self.stats["bytes_out"] += len(data)

    def _serve(self, call: Call, caller: int) -> Reply:
        """The reply to a checked call (under the lock)."""
        if call.op == "ping":
            return Reply(True)
        if call.op == "store_many":
            return Reply(True, results=tuple(self._store_one(*i) for i in call.items))
        if call.op == "store":
            return self._store_one(call.target, call.record, call.cas)
        t = int.from_bytes(call.target, "big")
        nodes = tuple(n.to_bytes(32, "big") for n in self.table.closest(t, self.p.k) if n != caller)
        if call.op == "find_node":
            return Reply(True, nodes)
        rec = self.store.get(call.target)
        return Reply(True, nodes, record_to_wire(rec) if rec else None)

    def _store_one(self, tgt: bytes, rec: Record, cas: int | None) -> Reply:
        """A replica's side of one store from the wire (under the lock)."""
        try:
            self._keep(tgt, rec, cas)
            return Reply(True)
        except RecordError as exc:
            self.stats["puts_rejected"] += 1
            if isinstance(exc, ForgedRecord):
                self.stats["records_forged"] += 1
            return Reply(False, error=str(exc))

    def _keep(self, tgt: bytes, new: Record, cas: int | None) -> None:
        """Validate and keep a record (under the lock); RecordError if refused. The same
        record again is a replica refresh, not a stale put."""
        old = self.store.get(tgt)
        if old != new:
            if old is None and self.stored_bytes + _size(new) > self.p.max_stored_bytes:
                self.stats["store_full"] += 1
                raise RecordError(f"store full ({self.stored_bytes} bytes held)")
            self._hold(tgt, accept_put(old, new, tgt, cas))

    def _hold(self, key: bytes, rec: Record) -> None:
        """Keep ``rec`` under ``key`` (under the lock), counting the bytes held."""
        old = self.store.get(key)
        self.stored_bytes += _size(rec) - (_size(old) if old is not None else 0)
        self.store[key] = rec

    # ------------------------------------------------------------ client side
    def rpc_many(self, nodes: list[int], call: Call) -> dict[int, Reply | None]:
        """Send one RPC to each node at once; {node: reply or None (no answer in time)}."""
        payload = Request.signed(self.key, call).to_bytes()
        timeout = self.p.rpc_timeout_ms / 1000.0
        pending = []
        for n in nodes:
            pending.append((n, self.s.get(self.keys.dht(id_hex(n)), payload=payload, timeout=timeout)))
        out: dict[int, Reply | None] = {}
        for n, handler in pending:
            rep = None
            for r in handler:
                if r.ok is not None:
                    rep = self._reply(r.ok.payload.to_bytes()) or rep
            out[n] = rep
        self._account(out, len(payload) * len(nodes))
        return out

    def rpc_all(self, nodes: list[int], call: Call) -> dict[int, Reply | None]:
        """The same RPC to ``nodes`` when they are every other node of the network (a
        small network's replica set): one query on every node's key at once, which the
        router fans out, so the request crosses the caller's link once instead of once per
        node. Replies are told apart by the key they come from; a node of ``nodes`` that
        does not answer in time is None, as in ``rpc_many``."""
        import zenoh

        payload = Request.signed(self.key, call).to_bytes()
        want = set(nodes)
        out: dict[int, Reply | None] = {n: None for n in nodes}
        for r in self.s.get(self.keys.dht_all, payload=payload, timeout=self.p.rpc_timeout_ms / 1000.0,
                            target=zenoh.QueryTarget.ALL, consolidation=zenoh.ConsolidationMode.NONE,
                            allowed_destination=zenoh.Locality.REMOTE):
            if r.ok is None:
                continue
            n = self.keys.parse_dht(str(r.ok.key_expr))
            if n in want:
                got = self._reply(r.ok.payload.to_bytes())
                if got is not None:
                    out[n] = got
        self._account(out, len(payload))
        return out

    def _reply(self, raw: bytes) -> Reply | None:
        """A reply that passes its schema; None (counted as malformed) otherwise."""
        try:
            return Reply.parse(raw)
        except WireError:
            with self.lock:
                self.stats["malformed"] += 1
                self.stats["malformed_replies"] += 1
            return None

    def _account(self, out: dict[int, Reply | None], sent: int) -> None:
        """Counts and routing-table upkeep after RPCs whose replies are ``out``."""
        with self.lock:
            self.stats["rpc_out"] += len(out)
            self.stats["bytes_out"] += sent
            for n, rep in out.items():
                if rep is None:
                    self.stats["rpc_timeouts"] += 1
                    self.table.remove(n)
                else:
                    self._met(n)

    def _met(self, n: int) -> None:
        """A node answered or asked (under the lock): into the table; a node the last
        small-network lookup did not find ends that snapshot (the network grew)."""
        self.table.seen(n, time.monotonic())
        self.known.add(n)
        small = self._small_network
        if small is not None and n not in small[1]:
            self._small_network = None

    def _whole_network(self, nodes: list[int]) -> bool:
        """Are ``nodes`` every other live node of a network smaller than k (the routing
        table's, holding at least what the last lookup that saw the whole network found)?
        Then every node is a replica of every key, and a query to every node's key
        reaches them (and any node the table has not met yet, a replica as well)."""
        with self.lock:
            small = self._small_network
            return (small is not None and time.monotonic() - small[0] < self.p.small_network_s
                    and len(nodes) > 1 and small[1] <= set(nodes) | {self.id})

    def _to_replicas(self, nodes: list[int], call: Call) -> dict[int, Reply | None]:
        """A store to a record's replicas: one query to all when they are the whole
        network, else one per replica."""
        if self._whole_network(nodes):
            with self.lock:
                self.stats["stores_to_all"] += 1
            return self.rpc_all(nodes, call)
        return self.rpc_many(nodes, call)

    def bootstrap(self, known: list[int], retry_s: float = 0.0) -> int:
        """Join: ping the known nodes, then look up our own id (fills the buckets); the
        number of known nodes that answered. ``retry_s``: ping again every 50 ms for this
        long while none answers (a node that has just declared its queryable may not be
        reachable yet: a query that finds no queryable ends at once, without a reply)."""
        deadline = time.monotonic() + retry_s
        while True:
            alive = [n for n, r in self.rpc_many([n for n in known if n != self.id], Call("ping")).items() if r]
            if alive or time.monotonic() >= deadline:
                break
            time.sleep(0.05)
        if alive:
            self.lookup(self.id)
        return len(alive)

    def lookup(self, target: int, want_value: bytes | None = None) -> tuple[list[int], dict[int, Record]]:
        """Iterative lookup with alpha parallel queries per round: the k closest live nodes
        to ``target`` and, for find_value, the valid records met on the way."""
        with self.lock:
            shortlist = {n: False for n in self.table.closest(target, self.p.k)}
        dead: set[int] = set()
        found: dict[int, Record] = {}
        rounds = 0
        best_before = None
        final = False
        op = Call("find_value" if want_value is not None else "find_node", target.to_bytes(32, "big"))
        while True:
            live = sorted((n for n in shortlist if n not in dead), key=lambda n: n ^ target)
            top = live[:self.p.k]
            cands = [n for n in live if not shortlist[n]]
            batch = [n for n in cands if n in top] if final else cands[:self.p.alpha]
            if not batch:
                break
            rounds += 1
            for n in batch:
                shortlist[n] = True
            for n, rep in self.rpc_many(batch, op).items():
                if rep is None or not rep.ok:
                    dead.add(n)
                    continue
                for b in rep.nodes:
                    m = int.from_bytes(b, "big")
                    if m != self.id and m not in shortlist:
                        shortlist[m] = False
                if want_value is not None and rep.record is not None:
                    try:
                        found[n] = validate_get(record_from_wire(rep.record), want_value)
                    except RecordError:
                        with self.lock:
                            self.stats["gets_rejected"] += 1
            if want_value is not None and len(found) >= self.p.read_quorum:
                break   # FIND_VALUE ends once enough replicas have answered with the value
            live = sorted((n for n in shortlist if n not in dead), key=lambda n: n ^ target)
            best = live[0] if live else None
            if best_before is not None and best is not None and (best ^ target) >= (best_before ^ target):
                final = True
            best_before = best
        result = sorted((n for n, q in shortlist.items() if q and n not in dead), key=lambda n: n ^ target)
        with self.lock:
            self.lookup_rounds.append(rounds)
            if len(result) < self.p.k and all(q for n, q in shortlist.items() if n not in dead):
                # every live node met was asked, and fewer than k answered: that is all of them
                self._small_network = (time.monotonic(), frozenset(result))
        return result[:self.p.k], found

    def _closest_for_put(self, t: int) -> list[int]:
        """The k closest live nodes to ``t``: from the table when a recent lookup found the
        whole network smaller than k (and the table still holds all of it), else by an
        iterative lookup."""
        with self.lock:
            small = self._small_network
            if small is not None and time.monotonic() - small[0] < self.p.small_network_s:
                have = self.table.closest(t, self.p.k)
                if len(have) < self.p.k and small[1] <= set(have):
                    self.stats["puts_without_lookup"] += 1
                    return have
        return self.lookup(t)[0]

    def replicas(self, t: int, closest: list[int]) -> tuple[bool, list[int]]:
        """Of the k closest to ``t`` (this node included): is this node one, and the others."""
        ranked = sorted(set(closest) | {self.id}, key=lambda n: n ^ t)[:self.p.k]
        return self.id in ranked, [n for n in ranked if n != self.id]

    def put(self, rec: Record, cas: int | None = None) -> int:
        """Store a signed record on the k closest nodes (this one too, if it is among
        them); the number of nodes that accepted it. RecordError if it is invalid."""
        rec.verify()
        key = rec.key
        t = int.from_bytes(key, "big")
        here, others = self.replicas(t, self._closest_for_put(t))
        ok = self._store_here(rec, cas) if here else 0
        replies = self._to_replicas(others, Call("store", key, rec, cas))
        ok += sum(1 for r in replies.values() if r and r.ok)
        return ok

    def _store_here(self, rec: Record, cas: int | None = None) -> int:
        """This node's own replica of a put: 1 if kept."""
        with self.lock:
            try:
                self._keep(rec.key, rec, cas)
                return 1
            except RecordError:
                self.stats["puts_rejected"] += 1
                return 0

    def put_many(self, recs: list[Record]) -> list[int]:
        """Store several signed records, each on its k closest nodes, with one RPC per
        node for up to MAX_STORE_BATCH records (nodes that get the same records share one
        request): a ledger peer writes the audit records of one co-signed tree head
        together, and here a store's cost is Zenoh's per message, not its bytes. Per
        record, the number of nodes that accepted it. RecordError if one is invalid
        (nothing is stored then)."""
        for r in recs:
            r.verify()
        counts = [0] * len(recs)
        for b0 in range(0, len(recs), MAX_STORE_BATCH):
            dest: dict[int, list[int]] = {}
            for i in range(b0, min(b0 + MAX_STORE_BATCH, len(recs))):
                t = int.from_bytes(recs[i].key, "big")
                here, others = self.replicas(t, self._closest_for_put(t))
                counts[i] += self._store_here(recs[i]) if here else 0
                for n in others:
                    dest.setdefault(n, []).append(i)
            groups: dict[tuple[int, ...], list[int]] = {}
            for n, idx in dest.items():
                groups.setdefault(tuple(idx), []).append(n)
            for idx, nodes in groups.items():
                call = Call("store_many", items=tuple((recs[i].key, recs[i], None) for i in idx))
                for rep in self._to_replicas(nodes, call).values():
                    if rep and rep.ok and len(rep.results) == len(idx):
                        for i, r in zip(idx, rep.results):
                            counts[i] += r.ok
        return counts

    def get(self, key: bytes) -> Record | None:
        """Quorum read: the newest valid record among the ``read_quorum`` closest replicas
        (this node's own copy counts if it is one); replicas that answered with nothing,
        an older or an invalid record are sent the newest (read-repair). None if the
        quorum answered and nobody has it; DHTError if the quorum did not answer."""
        t = int.from_bytes(key, "big")
        closest, found = self.lookup(t, key)
        here, others = self.replicas(t, closest)
        quorum = others[:self.p.read_quorum - (1 if here else 0)]
        answered = {n for n in quorum if n in found}
        ask = [n for n in quorum if n not in found]
        for n, rep in self.rpc_many(ask, Call("find_value", key)).items():
            if rep and rep.ok:
                answered.add(n)
                if rep.record is not None:
                    try:
                        found[n] = validate_get(record_from_wire(rep.record), key)
                    except RecordError:
                        with self.lock:
                            self.stats["gets_rejected"] += 1
        with self.lock:
            need = min(self.p.read_quorum, len(self.known) + 1)
        if len(answered) + (1 if here else 0) < need:
            raise DHTError(f"quorum not reached for {key.hex()[:16]}: {len(answered) + (1 if here else 0)} of "
                           f"{need} replicas answered within {self.p.rpc_timeout_ms:.0f} ms")
        with self.lock:
            mine = self.store.get(key)
        cands = list(found.values()) + ([mine] if mine else [])
        if not cands:
            return None
        newest = max(cands, key=lambda r: r.seq)
        stale = [n for n in quorum if found.get(n) is None or found[n].seq < newest.seq]
        if stale:
            self.rpc_many(stale, Call("store", key, newest))
            with self.lock:
                self.stats["read_repairs"] += len(stale)
        if here and (mine is None or mine.seq < newest.seq):
            with self.lock:
                self._hold(key, newest)
        return newest

    def republish(self, force: bool = False) -> int:
        """Re-store every held record on its current k closest (due every republish_s)."""
        if not force and time.monotonic() - self._last_republish < self.p.republish_s:
            return 0
        self._last_republish = time.monotonic()
        with self.lock:
            held = list(self.store.items())
        n = 0
        for key, rec in held:
            t = int.from_bytes(key, "big")
            closest, _ = self.lookup(t)
            self.rpc_many(self.replicas(t, closest)[1], Call("store", key, rec))
            n += 1
        with self.lock:
            self.stats["republished"] += n
        return n

    def close(self) -> None:
        self.queryable.undeclare()
