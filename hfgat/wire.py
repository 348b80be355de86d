"""Typed wire messages: frozen dataclasses with paired ``to_wire``/``from_wire``.

Every message is a msgpack map with a schema version ``v``, a type tag ``k`` and the
sender ``src``. ``decode`` checks all three and every field's type and shape and raises
:class:`hfgat.errors.WireError` for anything else, so a receiver can drop and count a
malformed or foreign message without crashing.

Vectors travel as flat lists of floats; a list of neighbour rows travels flat too
(``sensed`` is 7 floats per detection: track id, position, velocity).
"""

from __future__ import annotations

import json
import zlib
from dataclasses import dataclass
from typing import Any, ClassVar

import msgpack
import numpy as np

from .errors import WireError

SCHEMA_VERSION = 1
SENSED_WIDTH = 7
MAX_MESSAGE_BYTES = 1 << 20
MAX_INT = 1 << 53
"""the largest integer any field may hold (exact as a float; ids, ticks, versions and
counts of a real run stay far below it, so a huge value is a forgery)"""
MAX_ID = 1 << 20
"""the largest UAV id (or track id) a message may name, whatever the run's size"""
MAX_ABS = 1e9
"""the largest magnitude of a float field (metres, seconds, m/s, ms): far beyond any
mission, and small enough that squares and sums stay finite"""
MAX_WEIGHT = 1e6
"""the largest magnitude of a model weight or delta"""
MAX_ROWS = 1 << 14
"""at most this many detections or radio reports in one observation"""
MAX_VERSION_AHEAD = 64
"""a model broadcast this many versions ahead of the receiver's own is refused: a
region's version moves once per aggregated buffer of its UAVs' updates and every
broadcast reaches its receivers, so an honest one is never that far behind"""


# ---------------------------------------------------------------- field checks
def _get(d: dict, name: str, kind: str) -> Any:
    if name not in d:
        raise WireError(f"{kind}: missing field {name!r}")
    return d[name]


def _is_int(x: Any, lo: int, hi: int) -> bool:
    return isinstance(x, int) and not isinstance(x, bool) and lo <= x <= hi


def _int(d: dict, name: str, kind: str, lo: int = 0, hi: int = MAX_INT) -> int:
    x = _get(d, name, kind)
    if not _is_int(x, lo, hi):
        raise WireError(f"{kind}.{name}: expected an integer in [{lo}, {hi}] (got {x!r:.40})")
    return x


def _float(d: dict, name: str, kind: str, bound: float = MAX_ABS) -> float:
    x = _get(d, name, kind)
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not abs(x) <= bound:
        raise WireError(f"{kind}.{name}: expected a finite number of magnitude at most {bound:g} (got {x!r:.40})")
    return float(x)


def _float_array(x: Any, what: str, max_len: int = SENSED_WIDTH * MAX_ROWS) -> np.ndarray:
    """A list of bounded finite numbers (or of equal-length lists of them) as float64;
    one vectorized check."""
    if not isinstance(x, (list, tuple)):
        raise WireError(f"{what}: expected a list of numbers (got {type(x).__name__})")
    if len(x) > max_len:
        raise WireError(f"{what}: expected at most {max_len} entries (got {len(x)})")
    if any(isinstance(v, bool) for v in x):
        raise WireError(f"{what}: expected numbers (got a boolean)")
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise WireError(f"{what}: expected finite numbers") from None
    if not (np.abs(a) <= MAX_ABS).all():
        raise WireError(f"{what}: expected finite numbers of magnitude at most {MAX_ABS:g}")
    return a


def _floats(d: dict, name: str, kind: str, n: int | None = None, multiple: int = 1) -> tuple[float, ...]:
    a = _float_array(_get(d, name, kind), f"{kind}.{name}")
    if a.ndim != 1:
        raise WireError(f"{kind}.{name}: expected a flat list of numbers")
    if n is not None and len(a) != n:
        raise WireError(f"{kind}.{name}: expected {n} numbers (got {len(a)})")
    if len(a) % multiple:
        raise WireError(f"{kind}.{name}: expected a multiple of {multiple} numbers (got {len(a)})")
    return tuple(a.tolist())


def _ints(d: dict, name: str, kind: str, hi: int = MAX_ID, max_len: int = MAX_ROWS) -> tuple[int, ...]:
    x = _get(d, name, kind)
    if not isinstance(x, (list, tuple)) or len(x) > max_len or not all(_is_int(v, 0, hi) for v in x):
        raise WireError(f"{kind}.{name}: expected a list of at most {max_len} integers in [0, {hi}]")
    return tuple(x)


def _ids(a: np.ndarray, what: str, n: int = MAX_ID) -> None:
    """Every value of ``a`` is a whole number in [0, n): a UAV or track id."""
    if a.size and not ((a == np.floor(a)) & (a >= 0) & (a < n)).all():
        raise WireError(f"{what}: expected whole-number ids in [0, {n})")


def _str(d: dict, name: str, kind: str, maxlen: int = 256) -> str:
    x = _get(d, name, kind)
    if not isinstance(x, str) or len(x) > maxlen:
        raise WireError(f"{kind}.{name}: expected a string of at most {maxlen} characters")
    return x


def _vec(v) -> list[float]:
    """A vector as a list for msgpack (float subclasses such as numpy.float64 pack as floats)."""
    return v.tolist() if isinstance(v, np.ndarray) else list(v)


# ---------------------------------------------------------------- messages
@dataclass(frozen=True)
class RadioReport:
    """What a UAV broadcasts about itself each tick (its *reported* state)."""

    sender: int
    t: float
    pos: tuple[float, float, float]
    vel: tuple[float, float, float]

    def to_list(self) -> list:
        return [self.sender, self.t, *self.pos, *self.vel]

    @classmethod
    def from_list(cls, x: Any) -> "RadioReport":
        return cls.many([x])[0]

    @classmethod
    def many(cls, rows: Any) -> tuple["RadioReport", ...]:
        """Decode a list of [sender, t, 3 pos, 3 vel] rows with one vectorized check."""
        if not isinstance(rows, list):
            raise WireError("RadioReport: expected a list of reports")
        if not rows:
            return ()
        if not all(isinstance(r, (list, tuple)) and len(r) == 8 for r in rows):
            raise WireError("RadioReport: expected [sender, t, 3 pos, 3 vel] per report")
        if len(rows) > MAX_ROWS:
            raise WireError(f"RadioReport: expected at most {MAX_ROWS} reports (got {len(rows)})")
        if not all(_is_int(r[0], 0, MAX_ID - 1) for r in rows):
            raise WireError(f"RadioReport.sender: expected an integer in [0, {MAX_ID})")
        a = _float_array(rows, "RadioReport")
        return tuple(cls(int(r[0]), v[1], (v[2], v[3], v[4]), (v[5], v[6], v[7])) for r, v in zip(rows, a.tolist()))


@dataclass(frozen=True)
class Observation:
    """World -> agent, once per decision tick: own (noisy) state, goal, sensed
    neighbours (7 floats each: track id, absolute position, velocity) and the radio
    reports the channel delivered to this UAV this tick."""

    KIND: ClassVar[str] = "obs"
    src: str
    tick: int
    t: float
    uav: int
    pos: tuple[float, ...]
    vel: tuple[float, ...]
    goal: tuple[float, ...]
    sensed: tuple[float, ...] = ()
    radio: tuple[RadioReport, ...] = ()

    def body(self) -> dict:
        return {"tick": self.tick, "t": self.t, "uav": self.uav, "pos": _vec(self.pos),
                "vel": _vec(self.vel), "goal": _vec(self.goal), "sensed": _vec(self.sensed),
                "radio": [r.to_list() for r in self.radio]}

    @classmethod
    def from_body(cls, src: str, d: dict) -> "Observation":
        k = "Observation"
        sensed = _floats(d, "sensed", k, multiple=SENSED_WIDTH)
        _ids(np.asarray(sensed[::SENSED_WIDTH]), "Observation.sensed track id")
        return cls(src, _int(d, "tick", k), _float(d, "t", k), _int(d, "uav", k, hi=MAX_ID - 1),
                   _floats(d, "pos", k, 3), _floats(d, "vel", k, 3), _floats(d, "goal", k, 3),
                   sensed, RadioReport.many(_get(d, "radio", k)))

    def check_member(self, uav: int, n_uavs: int) -> None:
        """The run's membership: an observation on UAV ``uav``'s key is for that UAV and
        names only UAVs of the run (``n_uavs``); WireError otherwise."""
        if self.uav != uav:
            raise WireError(f"Observation: for UAV {self.uav} on the key of UAV {uav}")
        _ids(np.asarray(self.sensed[::SENSED_WIDTH]), "Observation.sensed track id", n_uavs)
        _ids(np.asarray([r.sender for r in self.radio]), "Observation.radio sender", n_uavs)


@dataclass(frozen=True)
class Action:
    """Agent -> world, once per tick: velocity command, the agent's CPU time for this
    decision (in total and per layer; -1 where a layer did not run), whether it was a
    reflexive manoeuvre, its running count of malformed messages, its broadcast, and
    its layer-1 risk per local neighbour (flat [id, risk, ...], for evaluation)."""

    KIND: ClassVar[str] = "act"
    src: str
    tick: int
    uav: int
    vcmd: tuple[float, ...]
    compute_ms: float
    malformed: int = 0
    report: RadioReport | None = None
    l1_ms: float = -1.0
    l2_ms: float = -1.0
    reflexive: bool = False
    risks: tuple[float, ...] = ()
    regional_risks: tuple[float, ...] = ()
    """layer 2's conflict probability per regional neighbour, flat [id, p, ...]"""
    shielded: bool = False
    """the safety shield replaced the command the decision chose (``agents.shield``)"""

    def body(self) -> dict:
        return {"tick": self.tick, "uav": self.uav, "vcmd": _vec(self.vcmd),
                "compute_ms": self.compute_ms, "malformed": self.malformed,
                "report": None if self.report is None else self.report.to_list(),
                "l1_ms": self.l1_ms, "l2_ms": self.l2_ms, "reflexive": self.reflexive, "risks": _vec(self.risks),
                "rrisks": _vec(self.regional_risks), "shielded": self.shielded}

    @classmethod
    def from_body(cls, src: str, d: dict) -> "Action":
        k = "Action"
        rep = _get(d, "report", k)
        refl, shielded = d.get("reflexive", False), d.get("shielded", False)
        if not isinstance(refl, bool) or not isinstance(shielded, bool):
            raise WireError("Action.reflexive, Action.shielded: expected true or false")
        return cls(src, _int(d, "tick", k), _int(d, "uav", k, hi=MAX_ID - 1), _floats(d, "vcmd", k, 3),
                   _float(d, "compute_ms", k), _int(d, "malformed", k),
                   None if rep is None else RadioReport.from_list(rep),
                   _float(d, "l1_ms", k) if "l1_ms" in d else -1.0, _float(d, "l2_ms", k) if "l2_ms" in d else -1.0,
                   refl, _floats(d, "risks", k, multiple=2) if "risks" in d else (),
                   _floats(d, "rrisks", k, multiple=2) if "rrisks" in d else (), shielded)

    def check_member(self, uav: int, n_uavs: int) -> None:
        """The run's membership: an action on UAV ``uav``'s key is that UAV's, broadcasts
        a report in its own name only, and rates UAVs of the run (``n_uavs``) with
        probabilities; WireError otherwise."""
        if self.uav != uav or not 0 <= uav < n_uavs:
            raise WireError(f"Action: of UAV {self.uav} on the key of UAV {uav} (a run of {n_uavs})")
        if self.report is not None and self.report.sender != uav:
            raise WireError(f"Action: UAV {uav} broadcasts a report in the name of {self.report.sender}")
        for name, flat in (("risks", self.risks), ("rrisks", self.regional_risks)):
            r = np.asarray(flat).reshape(-1, 2)
            _ids(r[:, 0], f"Action.{name} id", n_uavs)
            if not ((r[:, 1] >= 0) & (r[:, 1] <= 1)).all():
                raise WireError(f"Action.{name}: expected probabilities in [0, 1]")


@dataclass(frozen=True)
class Start:
    """Launcher -> world: every expected process is up; begin the mission."""

    KIND: ClassVar[str] = "start"
    src: str
    uavs: tuple[int, ...] = ()

    def body(self) -> dict:
        return {"uavs": list(self.uavs)}

    @classmethod
    def from_body(cls, src: str, d: dict) -> "Start":
        return cls(src, _ints(d, "uavs", "Start"))


@dataclass(frozen=True)
class Progress:
    """World -> launcher, about twice a second."""

    KIND: ClassVar[str] = "progress"
    src: str
    tick: int
    t: float
    duration: float
    alive: int
    reached: int
    collided: int

    def body(self) -> dict:
        return {"tick": self.tick, "t": self.t, "duration": self.duration, "alive": self.alive,
                "reached": self.reached, "collided": self.collided}

    @classmethod
    def from_body(cls, src: str, d: dict) -> "Progress":
        k = "Progress"
        return cls(src, _int(d, "tick", k), _float(d, "t", k), _float(d, "duration", k),
                   _int(d, "alive", k), _int(d, "reached", k), _int(d, "collided", k))


@dataclass(frozen=True)
class Done:
    """World -> launcher: the mission is over; results are at ``results_path``."""

    KIND: ClassVar[str] = "done"
    src: str
    reason: str
    results_path: str = ""

    def body(self) -> dict:
        return {"reason": self.reason, "results_path": self.results_path}

    @classmethod
    def from_body(cls, src: str, d: dict) -> "Done":
        return cls(src, _str(d, "reason", "Done"), _str(d, "results_path", "Done", 4096))


def _array(d: dict, name: str, kind: str, max_len: int = 1 << 20) -> np.ndarray:
    """float32 vector carried as little-endian bytes."""
    x = _get(d, name, kind)
    if not isinstance(x, (bytes, bytearray)) or len(x) % 4 or len(x) > 4 * max_len:
        raise WireError(f"{kind}.{name}: expected float32 bytes (got {type(x).__name__})")
    a = np.frombuffer(bytes(x), dtype="<f4")
    if not (np.abs(a) <= MAX_WEIGHT).all():
        raise WireError(f"{kind}.{name}: expected finite values of magnitude at most {MAX_WEIGHT:g}")
    return a


def _pack(a) -> bytes:
    return np.asarray(a, dtype="<f4").tobytes()


@dataclass(frozen=True, eq=False)
class GradUpdate:
    """UAV -> regional server: a privatised model delta against ``base_version``, with
    the UAV's evidence for the threat score (false-position discrepancies it saw).
    ``epsilon`` is the total the UAV's accountant has spent, ``release_epsilon`` the one
    this delta was released at (0: without noise), which sets its noise std; ``seq``
    numbers the UAV's releases, so the server counts what the network lost."""

    KIND: ClassVar[str] = "grad"
    src: str
    uav: int
    region: int
    base_version: int
    delta: np.ndarray
    samples: int = 0
    epsilon: float = 0.0
    discrepancies: tuple[int, ...] = ()
    release_epsilon: float = 0.0
    seq: int = 0
    """the UAV's release number (1, 2, ...): gaps are updates the network lost"""

    def body(self) -> dict:
        return {"uav": self.uav, "region": self.region, "base_version": self.base_version, "delta": _pack(self.delta),
                "samples": self.samples, "epsilon": self.epsilon, "discrepancies": list(self.discrepancies),
                "release_epsilon": self.release_epsilon, "seq": self.seq}

    @classmethod
    def from_body(cls, src: str, d: dict) -> "GradUpdate":
        k = "GradUpdate"
        return cls(src, _int(d, "uav", k, hi=MAX_ID - 1), _int(d, "region", k, hi=MAX_ID - 1), _int(d, "base_version", k),
                   _array(d, "delta", k),
                   _int(d, "samples", k), _float(d, "epsilon", k), _ints(d, "discrepancies", k),
                   _float(d, "release_epsilon", k), _int(d, "seq", k))


@dataclass(frozen=True, eq=False)
class ModelUpdate:
    """Regional server -> its UAVs: the versioned model (or the global model, region -1)."""

    KIND: ClassVar[str] = "model"
    src: str
    region: int
    version: int
    theta: np.ndarray
    server: str = ""

    def body(self) -> dict:
        return {"region": self.region, "version": self.version, "theta": _pack(self.theta), "server": self.server}

    @classmethod
    def from_body(cls, src: str, d: dict) -> "ModelUpdate":
        k = "ModelUpdate"
        region = _get(d, "region", k)
        if not _is_int(region, -1, MAX_ID - 1):
            raise WireError(f"ModelUpdate.region: expected an integer in [-1, {MAX_ID})")
        return cls(src, region, _int(d, "version", k), _array(d, "theta", k), _str(d, "server", k))


@dataclass(frozen=True)
class Threat:
    """Regional server -> its UAVs: the threat score of eq. 4 and its components."""

    KIND: ClassVar[str] = "threat"
    src: str
    region: int
    theta: float
    r_reject: float
    d_anomaly: float
    c_comm: float

    def body(self) -> dict:
        return {"region": self.region, "theta": self.theta, "r_reject": self.r_reject, "d_anomaly": self.d_anomaly,
                "c_comm": self.c_comm}

    @classmethod
    def from_body(cls, src: str, d: dict) -> "Threat":
        k = "Threat"
        vals = [_float(d, n, k) for n in ("theta", "r_reject", "d_anomaly", "c_comm")]
        if not all(0.0 <= v <= 1.0 for v in vals):
            raise WireError("Threat: expected values in [0, 1]")
        return cls(src, _int(d, "region", k, hi=MAX_ID - 1), *vals)


MAX_REPORT_BYTES = 16 << 20
"""the most a report's results may take once inflated (a ledger peer's with its whole
order is the largest, a few hundred kB)"""


@dataclass(frozen=True)
class Report:
    """A deployment's process -> the world, once at the mission's end: its results (the
    JSON document a local run's process writes to a file), deflated. Signed with the
    sender's enrolled key; ``src`` is its common name."""

    KIND: ClassVar[str] = "report"
    src: str
    packed: bytes

    @classmethod
    def of(cls, src: str, doc: dict) -> "Report":
        return cls(src, zlib.compress(json.dumps(doc).encode(), 6))

    def doc(self) -> dict:
        """The results; WireError if they inflate beyond MAX_REPORT_BYTES or are not a JSON map."""
        z = zlib.decompressobj()
        try:
            text = z.decompress(self.packed, MAX_REPORT_BYTES)
            if z.unconsumed_tail or not z.eof:
                raise WireError(f"Report: results beyond {MAX_REPORT_BYTES} bytes, or cut short")
            doc = json.loads(text)
        except (zlib.error, ValueError, RecursionError):
            raise WireError("Report: results are not deflated JSON") from None
        if not isinstance(doc, dict):
            raise WireError("Report: results are not a JSON map")
        return doc

    def body(self) -> dict:
        return {"packed": self.packed}

    @classmethod
    def from_body(cls, src: str, d: dict) -> "Report":
        x = _get(d, "packed", "Report")
        if not isinstance(x, bytes):
            raise WireError("Report.packed: expected bytes")
        return cls(src, x)


MESSAGES: dict[str, type] = {c.KIND: c for c in (Observation, Action, Start, Progress, Done, GradUpdate, ModelUpdate,
                                                 Threat, Report)}


def encode(msg: Any, signer: Any = None) -> bytes:
    """Message -> msgpack bytes with the envelope (version, kind, sender). With a
    ``signer`` (:class:`hfgat.control.ControlKey`) the body travels packed, as ``sb``,
    beside its signature ``sig``."""
    env = {"v": SCHEMA_VERSION, "k": msg.KIND, "src": msg.src}
    if signer is None:
        env["b"] = msg.body()
    else:
        env["sb"] = msgpack.packb(msg.body(), use_bin_type=True)
        env["sig"] = signer.sign(msg.KIND, msg.src, env["sb"])
    return msgpack.packb(env, use_bin_type=True)


def _unpack(data: Any, what: str, limit: int = MAX_MESSAGE_BYTES) -> Any:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise WireError(f"{what}: expected bytes (got {type(data).__name__})")
    if len(data) > limit:
        raise WireError(f"{what}: {len(data)} bytes exceed the {limit} limit")
    try:
        return msgpack.unpackb(data, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types
        raise WireError(f"{what}: not msgpack: {type(exc).__name__}") from None


def decode(data: bytes, expect: type | None = None, verify: Any = None) -> Any:
    """msgpack bytes -> message; WireError on anything malformed, foreign or unexpected.
    With ``verify`` (:class:`hfgat.control.ControlKey`) only a message signed with that
    key is accepted. Only a receiver that expects a Report takes one above
    MAX_MESSAGE_BYTES (up to MAX_REPORT_BYTES: a long mission's ledger order)."""
    limit = MAX_REPORT_BYTES if expect is Report else MAX_MESSAGE_BYTES
    env = _unpack(data, "message", limit)
    if not isinstance(env, dict):
        raise WireError(f"expected a msgpack map envelope (got {type(env).__name__})")
    if env.get("v") != SCHEMA_VERSION:
        raise WireError(f"expected schema version {SCHEMA_VERSION} (got {env.get('v')!r:.20})")
    kind = env.get("k")
    cls = MESSAGES.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise WireError(f"unknown message kind {kind!r:.30}; accepted: {sorted(MESSAGES)}")
    if expect is not None and cls is not expect:
        raise WireError(f"expected a {expect.KIND} message (got {kind})")
    src = env.get("src")
    if not isinstance(src, str) or len(src) > 256:
        raise WireError("envelope: expected a string 'src' of at most 256 characters")
    if "sb" in env:
        sb, sig = env.get("sb"), env.get("sig")
        if not isinstance(sb, bytes) or not isinstance(sig, bytes):
            raise WireError("envelope: expected bytes 'sb' and 'sig'")
        if verify is not None and not verify.verify(kind, src, sb, sig):
            raise WireError(f"{kind}: bad signature (not the run's control key)")
        body = _unpack(sb, "envelope.sb", limit)
    else:
        if verify is not None:
            raise WireError(f"{kind}: unsigned, and this receiver takes only messages signed with the run's control key")
        body = env.get("b")
    if not isinstance(body, dict):
        raise WireError("envelope: expected a map body")
    return cls.from_body(src, body)
