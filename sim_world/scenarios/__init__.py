"""Scenario registry. Each scenario is a module with ``DESCRIPTION``, a ``Params``
dataclass and ``generate(n, rng, params)``, and a TOML file of its defaults beside it."""

from __future__ import annotations

from importlib import import_module
from pathlib import Path

from .base import Scenario

NAMES = ("swap", "urban", "crossing", "random")
HERE = Path(__file__).parent


def module(name: str):
    if name not in NAMES:
        from hfgat.errors import ConfigError
        raise ConfigError(f"unknown scenario {name!r}; accepted: {', '.join(NAMES)} or a .toml file")
    return import_module(f"{__name__}.{name}")


def default_toml(name: str) -> Path:
    module(name)
    return HERE / f"{name}.toml"


__all__ = ["NAMES", "Scenario", "module", "default_toml"]
