"""The ledger's ordered decisions as the processes concerned read them.

A decision is a text transaction ``b"<kind words> key=value ..."`` ("quarantine uav=3
region=0", "adopt model version=4 sha256=...", "coordinator region=0 uav=1 was=0");
every ledger peer publishes the ordered ones as msgpack ``{"peer", "index", "tx"}``."""

from __future__ import annotations

import msgpack

from .errors import WireError

SUBMIT_COPIES = 2
"""a decision goes to this many distinct ledger peers at once (the ledger orders it once,
at the first of its copies' places in the order): one peer's copy can be lost on a lossy
link (Zenoh over UDP does not resend) or sit with a peer that has just crashed, and the
submitter then waits its resubmission period (a second) before trying again"""


def submit(session, keys, tx: bytes, peers: list[int]) -> None:
    """Submit a critical decision through each of ``peers`` (ledger peer indices)."""
    import zenoh

    for j in peers:
        # BLOCK: a decision must not be dropped by a congested queue (DROP is Zenoh's default)
        session.put(keys.ledger_submit(j), tx, congestion_control=zenoh.CongestionControl.BLOCK)


def submit_peers(first: int, members: int, copies: int = SUBMIT_COPIES) -> list[int]:
    """The peers a decision goes to: ``first`` and the next ones (mod ``members``)."""
    return [(first + i) % members for i in range(min(copies, members))]


def ordered_tx(raw: bytes) -> bytes:
    """The transaction of one message of the ordered stream; WireError if malformed."""
    try:
        tx = msgpack.unpackb(raw, raw=False)["tx"]
    except (ValueError, KeyError, TypeError, msgpack.UnpackException) as exc:
        raise WireError(f"not an ordered-decision message ({exc})") from None
    if not isinstance(tx, bytes):
        raise WireError("an ordered decision's tx must be bytes")
    return tx


def parse_decision(tx: bytes) -> tuple[str, dict[str, str]]:
    """(kind, fields): the kind is the words before the first key=value."""
    words = tx.decode(errors="replace").split()
    kind = " ".join(w for w in words if "=" not in w)
    return kind, dict(w.split("=", 1) for w in words if "=" in w)


def region_uav(tx: bytes, kind: str) -> tuple[int, int] | None:
    """(region, uav) of a decision of this kind, None if it is another kind; WireError
    if it is this kind but its fields are not integers."""
    k, f = parse_decision(tx)
    if k != kind:
        return None
    try:
        return int(f["region"]), int(f["uav"])
    except (KeyError, ValueError):
        raise WireError(f"{kind} decision needs integer region= and uav= (got {tx[:80]!r})") from None
