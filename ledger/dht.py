"""A Kademlia DHT node over the network (Zenoh queries), our own.

Every node answers RPCs on ``hfgat/<run>/dht/<node id hex>`` (a Zenoh queryable); a
caller sends one query per RPC with its own timeout in milliseconds, and a node that
does not answer in time counts as gone for that lookup (and leaves the caller's routing
table). Queries to the alpha nodes of a lookup round go out together, so a round costs
one round trip, not alpha of them.

RPCs (msgpack): ``ping``, ``find_node``, ``find_value``, ``store``. A request carries the
caller's Ed25519 public key and its signature over the request; the node id is
SHA-256 of that key (``ledger.kademlia.node_id``), so nobody picks where they sit and a
forged request is dropped (and counted). Values are the signed mutable records of
``ledger.records`` (BEP 44 style), validated on put (signature, key, sequence number,
compare-and-swap) and again by the reader on get.

In a network smaller than k every node is a replica of every key: a store then goes out
as one query on every node's key, which the router fans out (the record crosses the
storing node's link once, not once per replica; replies come back from each node's own
key).

Every request and reply is checked against its schema (``parse_request``, ``parse_body``,
``parse_reply``; records ``record_from_wire``: types, 32-byte keys and targets, bounded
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

import msgpack
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from hfgat.errors import WireError

from hfgat import ed25519
from .kademlia import ALPHA, K, RoutingTable, node_id
from .records import (MAX_SALT, MAX_SEQ, MAX_VALUE, ForgedRecord, Record, RecordError, accept_put, byte_string,
                      field, int_in, list_of, public_bytes, text, unpack_map, validate_get)

REQ_TAG = b"hfgat-dht-rpc/1|"


class DHTError(Exception):
    """A DHT operation that could not be completed (the message says why)."""


MAX_STORE_BATCH = 32
"""records in one store_many RPC"""
MAX_REQUEST_BYTES = 4 << 20
"""a request (a full store_many batch of the largest records is ~2.1 MB)"""
MAX_REPLY_BYTES = 1 << 20
MAX_NODES = 4 * K
"""node ids in one reply (an honest node sends at most k)"""
OPS = ("ping", "find_node", "find_value", "store", "store_many")


def id_hex(nid: int) -> str:
    return f"{nid:064x}"


def _size(r: Record) -> int:
    return len(r.value) + len(r.salt) + 128


def record_to_wire(r: Record) -> list:
    return [r.pub, r.salt, r.seq, r.value, r.sig]


# ------------------------------------------------------------ message schemas
def _record(x) -> Record:
    """A wire record [public key, salt, seq, value, signature]; WireError unless each
    field has its type and size (its signature is checked on put and on get)."""
    pub, salt, seq, value, sig = list_of(x, "record", 5, 5)
    return Record(byte_string(pub, "record.pub", sizes=(32,)), byte_string(salt, "record.salt", MAX_SALT),
                  int_in(seq, "record.seq", 0, MAX_SEQ), byte_string(value, "record.value", MAX_VALUE),
                  byte_string(sig, "record.sig", sizes=(64,)))


def record_from_wire(x) -> Record:
    """A record a replica returned; RecordError if it is not one."""
    try:
        return _record(x)
    except WireError as exc:
        raise RecordError(f"a record is [public key, salt, seq, value, signature] ({exc})") from None


def parse_request(raw: bytes) -> tuple[bytes, bytes, bytes]:
    """An RPC's envelope: (body, the caller's public key, its signature of the body)."""
    m = unpack_map(raw, "dht request", MAX_REQUEST_BYTES)
    return (byte_string(field(m, "body", "dht request"), "dht request.body", MAX_REQUEST_BYTES),
            byte_string(field(m, "pub", "dht request"), "dht request.pub", sizes=(32,)),
            byte_string(field(m, "sig", "dht request"), "dht request.sig", sizes=(64,)))


def _cas(x) -> int | None:
    return None if x is None else int_in(x, "dht cas", 0, MAX_SEQ)


def parse_body(body: bytes) -> tuple[str, dict]:
    """A signed request's body: (op, its checked arguments: target (32 bytes) for the
    lookups and store, record and cas for store, items [(target, record, cas)] for
    store_many)."""
    m = unpack_map(body, "dht body", MAX_REQUEST_BYTES)
    op = field(m, "op", "dht body")
    if op not in OPS:
        raise WireError(f"dht body.op: expected one of {', '.join(OPS)} (got {op!r:.40})")
    args: dict = {}
    if op in ("find_node", "find_value", "store"):
        args["target"] = byte_string(field(m, "target", "dht body"), "dht body.target", sizes=(32,))
    if op == "store":
        args["record"], args["cas"] = _record(field(m, "record", "dht body")), _cas(m.get("cas"))
    if op == "store_many":
        items = list_of(field(m, "items", "dht body"), "dht body.items", MAX_STORE_BATCH, 1)
        args["items"] = []
        for i in items:
            tgt, rec, cas = list_of(i, "dht body.items item", 3, 3)
            args["items"].append((byte_string(tgt, "dht item target", sizes=(32,)), _record(rec), _cas(cas)))
    return op, args


def parse_reply(raw: bytes) -> dict:
    """A node's reply: a map with ``ok`` (a boolean) and, as its op has them, ``nodes``
    (32-byte ids), ``record`` (checked by the reader: a bad one is refused and counted in
    gets_rejected), ``results`` (maps), ``error`` (text)."""
    m = unpack_map(raw, "dht reply", MAX_REPLY_BYTES)
    if not isinstance(field(m, "ok", "dht reply"), bool):
        raise WireError("dht reply.ok: expected a boolean")
    for b in list_of(m.get("nodes", []), "dht reply.nodes", MAX_NODES):
        byte_string(b, "dht reply.nodes", sizes=(32,))
    for r in list_of(m.get("results", []), "dht reply.results", MAX_STORE_BATCH):
        if not isinstance(r, dict):
            raise WireError("dht reply.results: expected maps")
    if "error" in m:
        text(m["error"], "dht reply.error", 1000)
    return m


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

    def __init__(self, session, base: str, key: Ed25519PrivateKey, params: DHTParams = DHTParams()) -> None:
        self.s, self.base, self.key, self.p = session, base, key, params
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
        self.key_expr = f"{base}/dht/{id_hex(self.id)}"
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
            body, pub, sig = parse_request(raw)
            if not ed25519.verify(pub, sig, REQ_TAG + body):
                with self.lock:
                    self.stats["forged"] += 1
                return
            op, args = parse_body(body)
        except WireError:
            with self.lock:
                self.stats["malformed"] += 1
            return
        caller = node_id(pub)
        with self.lock:
            self.stats["rpc_in"] += 1
            self._met(caller)
            reply = self._serve(op, args, caller)
        data = msgpack.packb(reply)
        query.reply(self.key_expr, data)    # its own key: a query to every node tells replies apart by it
        with self.lock:
            self.stats["bytes_out"] += len(data)

    def _serve(self, op: str, args: dict, caller: int) -> dict:
        """The reply to a checked request (``parse_body``; under the lock)."""
        if op == "ping":
            return {"ok": True}
        if op == "store_many":
            return {"ok": True, "results": [self._store_one(*i) for i in args["items"]]}
        tgt = args["target"]
        if op == "store":
            return self._store_one(tgt, args["record"], args["cas"])
        t = int.from_bytes(tgt, "big")
        nodes = [n.to_bytes(32, "big") for n in self.table.closest(t, self.p.k) if n != caller]
        if op == "find_node":
            return {"ok": True, "nodes": nodes}
        rec = self.store.get(tgt)
        return {"ok": True, "nodes": nodes, "record": record_to_wire(rec) if rec else None}

    def _store_one(self, tgt: bytes, rec: Record, cas: int | None) -> dict:
        """A replica's side of one store from the wire (under the lock)."""
        try:
            self._keep(tgt, rec, cas)
            return {"ok": True}
        except RecordError as exc:
            self.stats["puts_rejected"] += 1
            if isinstance(exc, ForgedRecord):
                self.stats["records_forged"] += 1
            return {"ok": False, "error": str(exc)}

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
    def _request(self, msg: dict) -> bytes:
        body = msgpack.packb(msg)
        return msgpack.packb({"body": body, "pub": self.pub, "sig": self.key.sign(REQ_TAG + body)})

    def rpc_many(self, nodes: list[int], msg: dict) -> dict[int, dict | None]:
        """Send one RPC to each node at once; {node: reply or None (no answer in time)}."""
        payload = self._request(msg)
        timeout = self.p.rpc_timeout_ms / 1000.0
        pending = []
        for n in nodes:
            pending.append((n, self.s.get(f"{self.base}/dht/{id_hex(n)}", payload=payload, timeout=timeout)))
        out: dict[int, dict | None] = {}
        for n, handler in pending:
            rep = None
            for r in handler:
                if r.ok is not None:
                    rep = self._reply(r.ok.payload.to_bytes()) or rep
            out[n] = rep
        self._account(out, len(payload) * len(nodes))
        return out

    def rpc_all(self, nodes: list[int], msg: dict) -> dict[int, dict | None]:
        """The same RPC to ``nodes`` when they are every other node of the network (a
        small network's replica set): one query on every node's key at once, which the
        router fans out, so the request crosses the caller's link once instead of once per
        node. Replies are told apart by the key they come from; a node of ``nodes`` that
        does not answer in time is None, as in ``rpc_many``."""
        import zenoh

        payload = self._request(msg)
        want = set(nodes)
        out: dict[int, dict | None] = {n: None for n in nodes}
        prefix = f"{self.base}/dht/"
        for r in self.s.get(f"{prefix}*", payload=payload, timeout=self.p.rpc_timeout_ms / 1000.0,
                            target=zenoh.QueryTarget.ALL, consolidation=zenoh.ConsolidationMode.NONE,
                            allowed_destination=zenoh.Locality.REMOTE):
            if r.ok is None:
                continue
            ident = str(r.ok.key_expr)[len(prefix):]
            n = int(ident, 16) if len(ident) == 64 and all(c in "0123456789abcdef" for c in ident) else None
            if n in want:
                got = self._reply(r.ok.payload.to_bytes())
                if got is not None:
                    out[n] = got
        self._account(out, len(payload))
        return out

    def _reply(self, raw: bytes) -> dict | None:
        """A reply that passes its schema; None (counted as malformed) otherwise."""
        try:
            return parse_reply(raw)
        except WireError:
            with self.lock:
                self.stats["malformed"] += 1
                self.stats["malformed_replies"] += 1
            return None

    def _account(self, out: dict[int, dict | None], sent: int) -> None:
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

    def _to_replicas(self, nodes: list[int], msg: dict) -> dict[int, dict | None]:
        """A store to a record's replicas: one query to all when they are the whole
        network, else one per replica."""
        if self._whole_network(nodes):
            with self.lock:
                self.stats["stores_to_all"] += 1
            return self.rpc_all(nodes, msg)
        return self.rpc_many(nodes, msg)

    def bootstrap(self, known: list[int], retry_s: float = 0.0) -> int:
        """Join: ping the known nodes, then look up our own id (fills the buckets); the
        number of known nodes that answered. ``retry_s``: ping again every 50 ms for this
        long while none answers (a node that has just declared its queryable may not be
        reachable yet: a query that finds no queryable ends at once, without a reply)."""
        deadline = time.monotonic() + retry_s
        while True:
            alive = [n for n, r in self.rpc_many([n for n in known if n != self.id], {"op": "ping"}).items() if r]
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
        op = {"op": "find_value" if want_value is not None else "find_node", "target": target.to_bytes(32, "big")}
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
                if rep is None or not rep.get("ok"):
                    dead.add(n)
                    continue
                for b in rep.get("nodes", ()):
                    if isinstance(b, bytes) and len(b) == 32:
                        m = int.from_bytes(b, "big")
                        if m != self.id and m not in shortlist:
                            shortlist[m] = False
                if want_value is not None and rep.get("record") is not None:
                    try:
                        found[n] = validate_get(record_from_wire(rep["record"]), want_value)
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
        msg = {"op": "store", "target": key, "record": record_to_wire(rec), "cas": cas}
        replies = self._to_replicas(others, msg)
        ok += sum(1 for r in replies.values() if r and r.get("ok"))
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
                msg = {"op": "store_many", "items": [[recs[i].key, record_to_wire(recs[i]), None] for i in idx]}
                for rep in self._to_replicas(nodes, msg).values():
                    res = rep.get("results") if rep and rep.get("ok") else None
                    if isinstance(res, list) and len(res) == len(idx):
                        for i, r in zip(idx, res):
                            counts[i] += bool(isinstance(r, dict) and r.get("ok"))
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
        for n, rep in self.rpc_many(ask, {"op": "find_value", "target": key}).items():
            if rep and rep.get("ok"):
                answered.add(n)
                if rep.get("record") is not None:
                    try:
                        found[n] = validate_get(record_from_wire(rep["record"]), key)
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
            self.rpc_many(stale, {"op": "store", "target": key, "record": record_to_wire(newest), "cas": None})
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
            self.rpc_many(self.replicas(t, closest)[1], {"op": "store", "target": key, "record": record_to_wire(rec), "cas": None})
            n += 1
        with self.lock:
            self.stats["republished"] += n
        return n

    def close(self) -> None:
        self.queryable.undeclare()
