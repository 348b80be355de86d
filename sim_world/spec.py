"""A run's world specification: scenario, counts, channel, sensors, dynamics, faults.

Built from the scenario's default TOML, then a user's TOML file, then command-line
overrides. Every table maps onto a frozen dataclass; an unknown key, a wrong type or a
value out of range is a :class:`hfgat.errors.ConfigError` that names it.
"""

from __future__ import annotations

import dataclasses
import stat
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hfgat.config import from_dict, require, to_dict
from hfgat.errors import ConfigError

from . import scenarios
from .dynamics import MultirotorParams, WindParams
from .radio import Fault, RadioParams
from .sensing import SensorParams

MAX_UAVS = 2000
"""largest swarm a run accepts: the README measures 500 UAV processes on this 2-core,
23 GB machine at 8-15 MB each (and 6-29 wall s per simulated s), so 2000 (8 routers at 250
UAVs each) is about what its memory can hold; beyond that a run cannot fit, let alone end"""

MAX_SEED = 2**63 - 1
"""seeds are non-negative 64-bit signed integers (numpy, msgpack and JSON all carry them)"""

MAX_DURATION_S = 86400.0
"""a mission is at most a day of simulated time (the scenarios' defaults are 25-180 s)"""

MAX_MAGNITUDE = 1e6
"""every number of a scenario (a distance in m, a speed, a rate, a time) is at most this
in magnitude: 1000 km, far beyond any scenario, and well inside what the wire carries"""

MAX_PARAM_INT = 10_000
"""an integer among a scenario's own parameters (buildings, flows, lanes) is at most this"""

MAX_TOML_BYTES = 1 << 20
"""a scenario file is a few hundred bytes; a larger one is not read"""


@dataclass(frozen=True)
class WorldParams:
    physics_hz: float = 50.0
    """physics rate, Hz (at least the decision rate, an integer multiple of it)"""
    decision_hz: float = 10.0
    """observation/decision rate, Hz"""
    uav_radius: float = 0.5
    """body radius, m: two UAVs collide closer than 2 r - tolerance"""
    collision_tolerance: float = 0.1
    """overlap tolerated before a contact counts as a collision, m"""
    goal_radius: float = 2.0
    """a UAV has reached its goal within this distance, m"""
    lockstep_deadline_s: float = 10.0
    """lockstep: wall seconds to wait for a tick's actions before going on without them"""
    stop_when_done: bool = True
    """end the mission early once every UAV has reached its goal, collided or died"""
    region_size: int = 30
    """UAVs per region (20-50 in the paper); a region's coordinator is its first id"""
    altitude_cap_m: float = 400.0
    """geofence ceiling; at a critical event a UAV proves (in zero knowledge) it is under it"""
    geofence_margin_m: float = 20.0
    """a UAV closer than this to the ceiling has a critical event (geofence approach)"""

    def __post_init__(self) -> None:
        require(self.decision_hz > 0 and self.physics_hz >= self.decision_hz, "world",
                f"need physics_hz >= decision_hz > 0 (got {self.physics_hz}, {self.decision_hz})")
        require(0.1 <= self.decision_hz and self.physics_hz <= 1000, "world",
                f"need 0.1 <= decision_hz and physics_hz <= 1000 Hz (got {self.decision_hz}, {self.physics_hz})")
        ratio = self.physics_hz / self.decision_hz
        require(abs(ratio - round(ratio)) < 1e-9, "world", f"physics_hz must be a multiple of decision_hz (got ratio {ratio})")
        require(self.uav_radius > 0 and 0 <= self.collision_tolerance < 2 * self.uav_radius, "world",
                "need uav_radius > 0 and 0 <= collision_tolerance < 2 * uav_radius")
        require(self.goal_radius > 0 and self.lockstep_deadline_s > 0, "world", "goal_radius and lockstep_deadline_s must be > 0")
        require(self.lockstep_deadline_s <= 3600, "world.lockstep_deadline_s",
                f"expected at most 3600 s (got {self.lockstep_deadline_s})")
        require(1 <= self.region_size <= MAX_UAVS, "world.region_size",
                f"expected 1 to {MAX_UAVS} (got {self.region_size})")
        require(self.altitude_cap_m > 0 and self.geofence_margin_m >= 0, "world",
                "need altitude_cap_m > 0 and geofence_margin_m >= 0")

    @property
    def substeps(self) -> int:
        return int(round(self.physics_hz / self.decision_hz))


@dataclass(frozen=True)
class RunSpec:
    scenario: str = "swap"
    """scenario name"""
    uavs: int = 12
    """number of UAVs"""
    duration: float = 25.0
    """mission time limit, simulated s"""
    seed: int = 0
    """root seed of the run"""
    params: dict = field(default_factory=dict)
    """the scenario's own parameters"""
    radio: RadioParams = RadioParams()
    sensors: SensorParams = SensorParams()
    dynamics: MultirotorParams = MultirotorParams()
    wind: WindParams = WindParams()
    world: WorldParams = WorldParams()
    faults: tuple[Fault, ...] = ()

    def __post_init__(self) -> None:
        require(self.uavs >= 1, "uavs", f"expected a positive integer (got {self.uavs})")
        require(self.uavs <= MAX_UAVS, "uavs", f"expected at most {MAX_UAVS} UAVs, what this machine and its "
                                               f"routers can hold (got {self.uavs})")
        require(self.duration > 0, "duration", f"expected a positive number of seconds (got {self.duration})")
        require(self.duration <= MAX_DURATION_S, "duration",
                f"expected at most {MAX_DURATION_S:g} s of simulated time (got {self.duration})")
        require(self.seed >= 0, "seed", f"expected a non-negative integer (got {self.seed})")
        require(self.seed <= MAX_SEED, "seed", f"expected an integer from 0 to 2**63 - 1 (got {self.seed})")
        _check_magnitudes(self, "scenario")
        d, w = self.dynamics, self.wind
        require(0 < d.max_tilt_deg < 90, "dynamics.max_tilt_deg", f"expected in (0, 90) degrees (got {d.max_tilt_deg})")
        require(d.descent_accel > 0, "dynamics.descent_accel", f"expected > 0 (got {d.descent_accel})")
        require(w.gust_sigma >= 0, "wind.gust_sigma", f"expected >= 0 m/s (got {w.gust_sigma})")
        require(w.gust_length > 0, "wind.gust_length", f"expected > 0 m (got {w.gust_length})")
        for i, f in enumerate(self.faults):
            for name in ("latency_ms", "jitter_ms"):
                v = getattr(f, name)
                require(v == -1.0 or v >= 0, f"faults[{i}].{name}", f"expected >= 0 or -1 (unchanged) (got {v})")

    @property
    def scenario_params(self):
        p = from_dict(scenarios.module(self.scenario).Params, self.params, "params")
        _check_magnitudes(p, "params", MAX_PARAM_INT)
        return p

    def build(self) -> scenarios.Scenario:
        """The scenario's start/goal/obstacle layout, reproducible from the seed."""
        rng = np.random.default_rng([self.seed, 0x5CE7])
        try:
            return scenarios.module(self.scenario).generate(self.uavs, rng, self.scenario_params)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None

    def to_dict(self) -> dict:
        return to_dict(self)


def _check_magnitudes(obj: Any, where: str, max_int: int | None = None) -> None:
    """Every float of dataclass ``obj`` (nested dataclasses and tuples included) is at most
    MAX_MAGNITUDE in magnitude, and with ``max_int`` every integer at most that."""
    def walk(v: Any, at: str) -> None:
        if dataclasses.is_dataclass(v):
            for f in dataclasses.fields(v):
                walk(getattr(v, f.name), f"{at}.{f.name}")
        elif isinstance(v, (list, tuple)):
            for i, x in enumerate(v):
                walk(x, f"{at}[{i}]")
        elif isinstance(v, float):
            require(abs(v) <= MAX_MAGNITUDE, at, f"expected a number of magnitude at most {MAX_MAGNITUDE:g} (got {v})")
        elif isinstance(v, int) and not isinstance(v, bool) and max_int is not None:
            require(abs(v) <= max_int, at, f"expected an integer of magnitude at most {max_int} (got {v})")

    walk(obj, where)


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _read_toml(path: Path) -> dict:
    accepted = "expected a TOML text file of a scenario (hfgat scenarios lists the built-in ones)"
    try:
        st = path.stat()
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError(f"scenario file {str(path)!r} is not a regular file; {accepted}")
        if st.st_size > MAX_TOML_BYTES:
            raise ConfigError(f"scenario file {str(path)!r} is {st.st_size} bytes, more than {MAX_TOML_BYTES}; {accepted}")
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"scenario file {str(path)!r} not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"invalid TOML in {path.name}: {' '.join(str(exc).split())}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"scenario file {str(path)!r} is not UTF-8 text; {accepted}") from None
    except RecursionError:
        raise ConfigError(f"scenario file {str(path)!r} nests too deeply; {accepted}") from None
    except ValueError as exc:       # e.g. an integer of more than 4300 digits
        raise ConfigError(f"scenario file {str(path)!r} does not parse ({' '.join(str(exc).split())[:120]}); "
                          f"{accepted}") from None
    except OSError as exc:
        raise ConfigError(f"scenario file {str(path)!r} cannot be read ({exc.strerror or exc}); {accepted}") from None


def load(scenario: str | None = None, overrides: dict[str, Any] | None = None) -> RunSpec:
    """Scenario name or TOML path (None: the embedded default ``swap``) plus overrides."""
    scenario = scenario or "swap"
    if scenario.endswith(".toml"):
        user = _read_toml(Path(scenario))
        name = user.get("scenario")
        if not isinstance(name, str):
            raise ConfigError(f"{Path(scenario).name}: expected a key scenario = one of {', '.join(scenarios.NAMES)}")
        data = _merge(_read_toml(scenarios.default_toml(name)), user)
    else:
        data = _read_toml(scenarios.default_toml(scenario))
    data = _merge(data, {k: v for k, v in (overrides or {}).items() if v is not None})
    spec = from_dict(RunSpec, data, "scenario")
    spec.scenario_params  # validate the scenario's own table now
    return spec


def from_plain(d: dict) -> RunSpec:
    """Inverse of ``RunSpec.to_dict`` (used by the world process)."""
    return from_dict(RunSpec, d, "spec")
