"""The ledger's ordered decisions as the processes concerned read them.

A decision is a text transaction ``b"<kind words> key=value ..."`` ("quarantine uav=3
region=0", "adopt model version=4 sha256=...", "coordinator region=0 uav=1 was=0");
every ledger peer publishes the ordered ones as msgpack ``{"peer", "index", "tx", "sig"}``,
signed with its Ed25519 key (``ordered_message``).

Who may decide: a decision names the region it concerns (``region=R``; none: region 0,
which merges the global model) and ends in `` sig=<hex>``, the Ed25519 signature of that
region's authority (its servers, ``sign_decision``). Ledger peers configured with the
authorities' keys refuse any other decision; one that a Byzantine peer puts into its
events anyway is ordered, and a process acts only on the decisions so signed
(``authorize``).

No single peer's word makes a decision take effect: up to f = floor((n - 1) / 3) of the
n peers may be Byzantine, and one of them (or any process on the network) could publish
a decision that was never ordered. A process acts on index i of the order once f + 1
peers of the run's membership have signed the same transaction at i, and on the indices
in order (``OrderedQuorum``): f + 1 signers hold at least one honest peer, and taking
the order as it comes instead would let f Byzantine peers make a later decision take
effect before an earlier one (say, two coordinator changes of one region).

Every copy is checked before it is used (``OrderedQuorum.offer``): a msgpack map of at
most MAX_ORDERED_BYTES, ``peer`` an integer (not a boolean) naming a member, ``index``
an integer from the next index to take effect up to MAX_AHEAD beyond it, ``tx`` 1 to
MAX_TX_BYTES bytes, ``sig`` 64 bytes, then the signature; and a member holds at most
MAX_HELD_BYTES of copies waiting for their quorum at a process. Anything else raises
WireError, which the process counts as malformed. A decision's own fields are checked
when it is acted on (``authorize``, ``region_uav``: decimal integers of at most 9
digits)."""

from __future__ import annotations

import msgpack

from .errors import ConfigError, WireError
from .identity import public_keys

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


def parse_decision(tx: bytes) -> tuple[str, dict[str, str]]:
    """(kind, fields): the kind is the words before the first key=value."""
    words = tx.decode(errors="replace").split()
    kind = " ".join(w for w in words if "=" not in w)
    return kind, dict(w.split("=", 1) for w in words if "=" in w)


def _small_int(v: str | None) -> int:
    """A decision's integer field: decimal digits only, at most MAX_FIELD_DIGITS
    (``int`` would take '+3', ' 3', '3_0' and thousands of digits); ValueError otherwise."""
    if v is None or not (v.isascii() and v.isdigit() and len(v) <= MAX_FIELD_DIGITS):
        raise ValueError(f"not a small non-negative integer: {str(v)[:20]!r}")
    return int(v)


def region_uav(tx: bytes, kind: str) -> tuple[int, int] | None:
    """(region, uav) of a decision of this kind, None if it is another kind; WireError
    if it is this kind but its fields are not non-negative integers of at most
    MAX_FIELD_DIGITS digits (whether they name a region and a UAV of the run is the
    caller's to check)."""
    k, f = parse_decision(tx)
    if k != kind:
        return None
    try:
        return _small_int(f.get("region")), _small_int(f.get("uav"))
    except ValueError:
        raise WireError(f"{kind} decision needs integer region= and uav= (got {tx[:80]!r})") from None


ORDERED_DOMAIN = b"hfgat-ordered/1|"
MAX_TX_BYTES = 64 * 1024
"""a decision (transaction) is at most this long, here and at the ledger peers (the
blockchain-logging baseline's whole records are ~2 kB)"""
MAX_ORDERED_BYTES = MAX_TX_BYTES + 1024
MAX_HELD_BYTES = 4 << 20
"""per member, the copies a process holds for indices still waiting for their quorum
(a Byzantine member could otherwise make it hold MAX_AHEAD copies of MAX_TX_BYTES)"""
MAX_FIELD_DIGITS = 9
GAP_S = 2.0
"""a process that missed an index of the order (it subscribed late, or every copy of it
was lost) goes on past it once a later index has had its quorum this long"""
MAX_AHEAD = 10_000
"""copies for indices this far beyond the next one to take effect are refused (a
Byzantine peer cannot make a process hold copies without bound)"""


def ordered_signed_part(base: str, peer: int, index: int, tx: bytes) -> bytes:
    """What a ledger peer signs for the transaction at ``index`` of its order, in the
    run whose key base is ``base`` (a signature cannot be replayed into another run)."""
    b = base.encode()
    return ORDERED_DOMAIN + len(b).to_bytes(2, "big") + b + peer.to_bytes(2, "big") + index.to_bytes(8, "big") + tx


def ordered_message(key, base: str, peer: int, index: int, tx: bytes) -> bytes:
    """One message of a peer's ordered stream (``key``: its Ed25519PrivateKey)."""
    return msgpack.packb({"peer": peer, "index": index, "tx": tx,
                          "sig": key.sign(ordered_signed_part(base, peer, index, tx))})


class OrderedQuorum:
    """The decisions that take effect at one process, from the copies that the ledger
    peers publish (module docstring). ``offer`` takes one message and returns the
    transactions that take effect now, in the order's order; a message that is not a
    validly signed copy from a member raises WireError and changes nothing."""

    def __init__(self, base: str, peer_keys: list[bytes], gap_s: float = GAP_S) -> None:
        from hfgat.ed25519 import verify

        if len(peer_keys) < 1 or not all(isinstance(k, bytes) and len(k) == 32 for k in peer_keys):
            raise ValueError("peer_keys: the members' 32-byte Ed25519 public keys")
        self._verify = verify
        self.base, self.keys, self.gap_s = base, list(peer_keys), gap_s
        self.need = (len(peer_keys) - 1) // 3 + 1
        self.next = 0
        """the next index of the order to take effect"""
        self.votes: dict[int, dict[int, bytes]] = {}
        """index -> peer -> the transaction it signed there (its first; a second is a conflict)"""
        self.ready_at: dict[int, float] = {}
        """indices past ``next`` that have a quorum, and since when"""
        self.counts = {"copies": 0, "applied": 0, "skipped": 0, "conflicting": 0, "late": 0, "over_budget": 0}
        self.held = [0] * len(self.keys)
        """per member, the bytes of its copies in ``votes`` (at most MAX_HELD_BYTES)"""

    def offer(self, raw: bytes, now: float) -> list[bytes]:
        if not isinstance(raw, (bytes, bytearray)) or len(raw) > MAX_ORDERED_BYTES:
            raise WireError(f"not an ordered-decision message (more than {MAX_ORDERED_BYTES} bytes)")
        try:
            m = msgpack.unpackb(raw, raw=False)
            peer, index, tx, sig = m["peer"], m["index"], m["tx"], m["sig"]
        except Exception as exc:    # msgpack's own kinds, and KeyError or TypeError for a map that is not one
            raise WireError(f"not an ordered-decision message ({type(exc).__name__})") from None
        if not (isinstance(peer, int) and not isinstance(peer, bool) and 0 <= peer < len(self.keys)):
            raise WireError(f"ordered decision from peer {str(peer)[:20]!r}: the members are 0..{len(self.keys) - 1}")
        if not (isinstance(index, int) and not isinstance(index, bool) and 0 <= index):
            raise WireError("an ordered decision needs an integer index >= 0")
        if index >= self.next + MAX_AHEAD:
            raise WireError(f"ordered decision at index {index}, more than {MAX_AHEAD} beyond the next ({self.next})")
        if not (isinstance(tx, bytes) and 0 < len(tx) <= MAX_TX_BYTES and isinstance(sig, bytes) and len(sig) == 64):
            raise WireError(f"an ordered decision needs tx of 1 to {MAX_TX_BYTES} bytes and a 64-byte sig")
        if not self._verify(self.keys[peer], sig, ordered_signed_part(self.base, peer, index, tx)):
            raise WireError(f"ordered decision with a bad signature of peer {peer}")
        self.counts["copies"] += 1
        if index < self.next:
            self.counts["late"] += 1      # taken effect (or gone past) already
            return self.poll(now)
        got = self.votes.get(index, {})
        if peer in got:
            if got[peer] != tx:
                self.counts["conflicting"] += 1     # a Byzantine peer: its first copy stands
            return self.poll(now)
        if self.held[peer] + len(tx) > MAX_HELD_BYTES:
            self.counts["over_budget"] += 1
            raise WireError(f"peer {peer} holds {self.held[peer]} bytes of copies waiting for their quorum here "
                            f"(at most {MAX_HELD_BYTES})")
        got = self.votes.setdefault(index, got)
        got[peer] = tx
        self.held[peer] += len(tx)
        if index not in self.ready_at and self._quorum(index) is not None:
            self.ready_at[index] = now
        return self.poll(now)

    def _quorum(self, index: int) -> bytes | None:
        tally: dict[bytes, int] = {}
        for tx in self.votes.get(index, {}).values():
            tally[tx] = tally.get(tx, 0) + 1
            if tally[tx] >= self.need:
                return tx
        return None

    def poll(self, now: float) -> list[bytes]:
        """The transactions that take effect now: the next indices in order while each has
        its quorum, past a missing one only after GAP_S (see ``gap_s``)."""
        out = []
        while True:
            tx = self._quorum(self.next) if self.next in self.ready_at else None
            if tx is not None:
                out.append(tx)
                self.counts["applied"] += 1
                self._advance(self.next + 1)
                continue
            later = [i for i in self.ready_at if i > self.next]
            if later and now - self.ready_at[min(later)] >= self.gap_s:
                self.counts["skipped"] += min(later) - self.next
                self._advance(min(later))
                continue
            return out

    def _advance(self, to: int) -> None:
        for i in [i for i in self.votes if i < to]:
            for peer, tx in self.votes.pop(i).items():
                self.held[peer] -= len(tx)
        for i in [i for i in self.ready_at if i < to]:
            del self.ready_at[i]
        self.next = to


DECISION_DOMAIN = b"hfgat-decision/1|"


def _decision_signed_part(base: str, text: bytes) -> bytes:
    b = base.encode()
    return DECISION_DOMAIN + len(b).to_bytes(2, "big") + b + text


def sign_decision(key, base: str, text: bytes) -> bytes:
    """The transaction of a decision: its text and its region authority's signature."""
    if b" sig=" in text:
        raise ValueError("a decision's text cannot hold ' sig='")
    return text + b" sig=" + key.sign(_decision_signed_part(base, text)).hex().encode()


def authorize(tx: bytes, base: str, authorities: list[bytes]) -> bytes:
    """The text of decision ``tx`` if the authority of the region it concerns signed it
    in this run; WireError naming what is wrong otherwise."""
    from hfgat.ed25519 import verify

    text, sep, sig = tx.rpartition(b" sig=")
    if not sep:
        raise WireError(f"unsigned decision {tx[:60]!r}")
    try:
        region = _small_int(parse_decision(text)[1].get("region", "0"))
        sig_b = bytes.fromhex(sig.decode())
    except (ValueError, UnicodeDecodeError):
        raise WireError(f"decision with a bad region or signature field {tx[:60]!r}") from None
    if not 0 <= region < len(authorities):
        raise WireError(f"decision for region {region}: the regions are 0..{len(authorities) - 1}")
    if not verify(authorities[region], sig_b, _decision_signed_part(base, text)):
        raise WireError(f"decision not signed by region {region}'s authority {text[:60]!r}")
    return text


class DecisionStream:
    """What a process acts on: the decisions that f + 1 ledger peers ordered
    (``OrderedQuorum``) and that the region they concern signed (``authorize``)."""

    def __init__(self, base: str, ledger_keys: list[bytes], authority_keys: list[bytes]) -> None:
        self.base, self.authorities = base, list(authority_keys)
        self.quorum = OrderedQuorum(base, ledger_keys)
        self.unauthorized = 0
        self.malformed = 0
        """decisions ordered and signed whose fields do not parse (``coordinators``)"""

    def offer(self, raw: bytes, now: float) -> list[tuple[bytes, bytes]]:
        """(transaction, text) of each decision that takes effect now; WireError (and
        nothing changes) for a copy that is not a member's validly signed one."""
        out = []
        for tx in self.quorum.offer(raw, now):
            try:
                out.append((tx, authorize(tx, self.base, self.authorities)))
            except WireError:
                self.unauthorized += 1      # ordered, and not ours to act on
        return out

    def coordinators(self, raw: bytes, now: float) -> list[tuple[bytes, int, int]]:
        """(transaction, region, uav) of each coordinator change that takes effect now
        (``offer``); a malformed one is counted in ``malformed``."""
        out = []
        for tx, text in self.offer(raw, now):
            try:
                got = region_uav(text, "coordinator")
            except WireError:
                self.malformed += 1
                continue
            if got is not None:
                out.append((tx, *got))
        return out

    @property
    def counts(self) -> dict:
        return {**self.quorum.counts, "unauthorized": self.unauthorized, "malformed": self.malformed}


def decision_stream(base: str, ledger_hexes, authority_hexes) -> DecisionStream | None:
    """The DecisionStream of a ledger membership's ``peer_keys`` and ``authority_keys``
    (hex; None: no ledger); ConfigError for bad or missing keys."""
    if not ledger_hexes:
        return None
    peers = public_keys(ledger_hexes, "peer_keys")
    if not authority_hexes:
        raise ConfigError("authority_keys: the regions' public keys (hex), needed with peer_keys")
    return DecisionStream(base, peers, public_keys(authority_hexes, "authority_keys"))
