"""Proof intake and audit records: a UAV's critical event on ``ledger/store/<i>`` is
queued for the peer's worker thread, checked (its UAV's registered key, signature and
compliance proofs) and appended to the peer's witnessed log; once a co-signed tree head
covers it, its audit record (inclusion proof and the head) is signed and stored in the
DHT. The DHT calls block, so all of it runs on the worker, off Zenoh's callback threads.
"""

from __future__ import annotations

import queue
import sys
import threading
import time
from collections import deque
from pathlib import Path

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from hfgat import ed25519
from hfgat.errors import WireError
from hfgat.ledger_wire import MAX_STORE_BYTES, CriticalEvent, entry_signed_part
from hfgat.records import sign

from . import merkle
from .audit import AuditRecord, audit_salt
from .meter import Meter
from .witnessed_log import WitnessedLog
from compliance.zk import verify_bundle

MAX_JOBS = 2000
"""jobs (critical events to check, audit records to write) queued for the worker"""
AUDIT_DELAYS_KEPT = 10_000
"""the newest records' delays (intake to stored) a peer reports"""
WORK_POLL_S = 0.05
"""the worker's wake-up period when no job comes"""


class Intake:
    def __init__(self, index: int, key: Ed25519PrivateKey, uav_pubs: list[bytes] | None, log: WitnessedLog, dht,
                 meter: Meter, lock: threading.Lock, out: str) -> None:
        """``uav_pubs``: the UAVs' registered keys by id (None: any key a submission
        carries); ``dht``: a ``ledger.dht.DHTNode``; ``out``: a directory the audit records
        are also written to ("" : none)."""
        self.index, self.key, self.uav_pubs, self.log, self.dht = index, key, uav_pubs, log, dht
        self.meter, self.lock, self.out = meter, lock, out
        self.entries: dict[bytes, dict] = {}
        """the log's entries by leaf hash"""
        self.audited_upto = 0
        """entries of this log before this index have had their audit record written"""
        self.delays_ms: deque[float] = deque(maxlen=AUDIT_DELAYS_KEPT)
        """per audit record stored, how long after its event was taken (ms)"""
        self.reject_reasons: dict[str, int] = {}
        self.counts = {"proofs_received": 0, "proofs_rejected": 0, "jobs_dropped": 0, "logged": 0,
                       "audit_records_stored": 0, "audit_store_replicas": 0, "audit_store_failed": 0}
        self.jobs: queue.Queue = queue.Queue(MAX_JOBS)

    def on_store(self, raw: bytes) -> None:
        """A critical event came: queued for the worker (one too big is not even queued)."""
        if len(raw) > MAX_STORE_BYTES:
            with self.lock:
                self.counts["proofs_received"] += 1
            self.reject("malformed")
            return self.meter.malformed_message("store")
        self.job(("store", raw))

    def audit_due(self, size: int) -> None:
        """A co-signed head of ``size`` entries came: its audit records are to be written."""
        self.job(("audit", size))

    def job(self, job) -> None:
        try:
            self.jobs.put_nowait(job)
        except queue.Full:
            self.counts["jobs_dropped"] += 1

    def drop_queued(self) -> None:
        """Stopping: the jobs still queued are counted as dropped."""
        if self.jobs.qsize():
            self.counts["jobs_dropped"] += self.jobs.qsize()

    def reject(self, why: str) -> None:
        with self.lock:
            self.counts["proofs_rejected"] += 1
            self.reject_reasons[why] = self.reject_reasons.get(why, 0) + 1

    def check_submission(self, raw: bytes) -> tuple[int, bytes, str, bytes, bytes]:
        """(uav, pub, event, proof, sig) of a valid critical-event submission: signed by
        its UAV's registered key (``uav_keys``) and its proofs valid; ValueError naming
        what is wrong otherwise."""
        try:
            uav, pub, event, proof, sig = CriticalEvent.parse(raw)
        except WireError:
            raise ValueError("malformed") from None
        if self.uav_pubs is not None and not (0 <= uav < len(self.uav_pubs) and pub == self.uav_pubs[uav]):
            raise ValueError("not the UAV's registered key")
        if not ed25519.verify(pub, sig, entry_signed_part(uav, event, proof)):
            raise ValueError("bad signature")
        try:
            verify_bundle(proof, event.encode())
        except (ValueError, IndexError, UnicodeDecodeError):
            raise ValueError("proof does not verify") from None
        return uav, pub, event, proof, sig

    def take_proof(self, raw: bytes) -> None:
        """A UAV's critical event: check its signature and proofs, then append it to this
        peer's log (its witnesses co-sign the log's next head, ``WitnessedLog.request``)."""
        with self.lock:
            self.counts["proofs_received"] += 1
        try:
            uav, pub, event, proof, sig = self.check_submission(raw)
        except ValueError as exc:
            if str(exc) == "malformed":
                self.meter.malformed_message("store")
            return self.reject(str(exc))
        lh = merkle.leaf_hash(entry_signed_part(uav, event, proof) + sig)
        with self.lock:
            if lh in self.entries:
                return
            self.entries[lh] = {"uav": uav, "pub": pub, "event": event, "proof": proof, "sig": sig,
                                "taken_at": time.monotonic()}
            self.log.hashes.append(lh)
            self.counts["logged"] += 1

    def write_audit(self) -> None:
        """Audit records of this peer's entries now under a co-signed tree head: each
        with its inclusion proof and the tree head, signed by this peer and stored in the
        DHT under H(peer key || "audit|" H(proof))."""
        with self.lock:
            if self.log.cosigned is None:
                return
            size, root, sigs = self.log.cosigned
            hashes = self.log.hashes[:size]
            todo = [(i, self.entries[hashes[i]]) for i in range(self.audited_upto, size)]
            self.audited_upto = max(self.audited_upto, size)
        made = []
        for i, e in todo:
            rec = AuditRecord(e["uav"], e["pub"], e["event"], e["proof"], e["sig"], self.index, i, size,
                              tuple(merkle.inclusion_path(i, hashes)), root, tuple(sorted(sigs.items())))
            made.append((rec.to_json(), sign(self.key, rec.to_bytes(), size, audit_salt(e["proof"]))))
        if not made:
            return
        try:
            replicas = self.dht.put_many([r for _, r in made])    # one RPC for the batch (to all replicas at once in a small network)
        except Exception as exc:  # a DHT failure must not stop the peer; it is counted
            print(f"ledger {self.index}: audit store failed: {exc}", file=sys.stderr)
            replicas = [0] * len(made)
        stored_at = time.monotonic()
        with self.lock:
            for n, (_, e) in zip(replicas, todo):
                if n:
                    self.counts["audit_records_stored"] += 1
                    self.counts["audit_store_replicas"] += n
                    self.delays_ms.append(round((stored_at - e["taken_at"]) * 1000.0, 2))
                else:
                    self.counts["audit_store_failed"] += 1
        if self.out:
            d = Path(self.out) / "audit"
            d.mkdir(parents=True, exist_ok=True)
            for text, dht_rec in made:
                (d / f"{dht_rec.key.hex()}.json").write_text(text)

    def work_once(self, now_please: bool = False) -> None:
        """One turn of the worker: the next job if one comes within WORK_POLL_S, then,
        with none left, the log's request for a co-signed head if one is due
        (``now_please``: at once, when stopping)."""
        try:
            kind, arg = self.jobs.get(timeout=WORK_POLL_S)
        except queue.Empty:
            kind = None
        if kind == "store":
            self.take_proof(arg)
        elif kind == "audit":
            self.write_audit()
        if self.jobs.empty():
            self.log.request(now_please)
