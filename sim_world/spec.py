"""A run's world specification: scenario, counts, channel, sensors, dynamics, faults.

Built from the scenario's default TOML, then a user's TOML file, then command-line
overrides. Every table maps onto a frozen dataclass; an unknown key, a wrong type or a
value out of range is a :class:`hfgat.errors.ConfigError` that names it.
"""

from __future__ import annotations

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
        ratio = self.physics_hz / self.decision_hz
        require(abs(ratio - round(ratio)) < 1e-9, "world", f"physics_hz must be a multiple of decision_hz (got ratio {ratio})")
        require(self.uav_radius > 0 and 0 <= self.collision_tolerance < 2 * self.uav_radius, "world",
                "need uav_radius > 0 and 0 <= collision_tolerance < 2 * uav_radius")
        require(self.goal_radius > 0 and self.lockstep_deadline_s > 0, "world", "goal_radius and lockstep_deadline_s must be > 0")
        require(self.region_size >= 1, "world.region_size", f"expected >= 1 (got {self.region_size})")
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
        require(self.duration > 0, "duration", f"expected a positive number of seconds (got {self.duration})")
        require(self.seed >= 0, "seed", f"expected a non-negative integer (got {self.seed})")

    @property
    def scenario_params(self):
        return from_dict(scenarios.module(self.scenario).Params, self.params, "params")

    def build(self) -> scenarios.Scenario:
        """The scenario's start/goal/obstacle layout, reproducible from the seed."""
        rng = np.random.default_rng([self.seed, 0x5CE7])
        try:
            return scenarios.module(self.scenario).generate(self.uavs, rng, self.scenario_params)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None

    def to_dict(self) -> dict:
        return to_dict(self)


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _read_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"scenario file {str(path)!r} not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"invalid TOML in {path.name}: {exc}") from None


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
