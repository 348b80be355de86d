"""A deployment's processes send their results over the bus at the mission's end
(``report/<common name>``, :class:`hfgat.wire.Report`, signed with the sender's enrolled
key), so that ``hfgat world`` on the base station writes one ``results.json`` for a swarm
whose processes ran on several hosts."""

from __future__ import annotations

import os
import socket
import time

from . import wire
from .keys import Keys
from .proc import pss_mb

REPORT_WAIT_S = 5.0
"""how long a process waits for the world's collector to be reachable before it sends
its report anyway (and ends)"""


def process_facts() -> dict:
    """What this process can say of itself: host, pid, CPU seconds, proportional memory."""
    return {"host": socket.gethostname(), "pid": os.getpid(), "cpu_s": round(time.process_time(), 3),
            "pss_mb": pss_mb(os.getpid())}


def send_report(session, keys: Keys, cn: str, doc: dict, signer, wait_s: float = REPORT_WAIT_S) -> bool:
    """Put ``doc`` (with this process's facts) as ``cn``'s signed report once a collector
    listens, or after ``wait_s``; True if one listened. Never raises: a process that
    cannot report still ends cleanly."""
    import zenoh

    try:
        msg = wire.encode(wire.Report.of(cn, {**doc, "process": process_facts()}), signer)
        pub = session.declare_publisher(keys.report(cn), congestion_control=zenoh.CongestionControl.BLOCK)
        end = time.monotonic() + wait_s
        while not pub.matching_status.matching and time.monotonic() < end:
            time.sleep(0.05)
        heard = pub.matching_status.matching
        pub.put(msg)
        time.sleep(0.2)                 # let the put leave before the session closes
        pub.undeclare()
        return heard
    except Exception as exc:            # noqa: BLE001 - the report is best effort
        print(f"{cn}: could not send its report: {type(exc).__name__}: {exc}", flush=True)
        return False
