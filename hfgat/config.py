"""Typed configuration from plain dicts (TOML tables): frozen dataclasses, unknown keys
and wrong types are errors that name the key and what is accepted."""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any, TypeVar

from .errors import ConfigError

T = TypeVar("T")

MAX_INT = 2**63 - 1
"""integers of a config are 64-bit signed, as TOML's are; a longer one is an error (before
any message formats it: Python refuses to print integers of more than 4300 digits)"""


def _show(value: Any, limit: int = 80) -> str:
    """``repr(value)`` for a message, on one line and shortened."""
    if isinstance(value, int) and value.bit_length() > 256:
        return f"an integer of {value.bit_length()} bits"     # (Python prints none of more than 4300 digits)
    text = repr(value)
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _check(value: Any, tp: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        # an optional field (``X | None``): None, or what X accepts
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None and len(args) < len(typing.get_args(tp)):
            return None
        return _check(value, args[0], where) if len(args) == 1 else value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number (got {_show(value)})")
        if isinstance(value, int) and abs(value) > MAX_INT:
            raise ConfigError(f"{where}: expected a finite number of magnitude below 2**63 (got {_show(value)})")
        if not math.isfinite(value):
            raise ConfigError(f"{where}: expected a finite number (got {value!r})")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer (got {_show(value)})")
        if abs(value) > MAX_INT:
            raise ConfigError(f"{where}: expected an integer of magnitude below 2**63 (got {_show(value)})")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false (got {_show(value)})")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string (got {_show(value)})")
        return value
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list (got {_show(value)})")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_check(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: expected {len(args)} values (got {len(value)})")
        return tuple(_check(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, where)
    return value


def from_dict(cls: type[T], data: Any, where: str = "config") -> T:
    """Build dataclass ``cls`` from ``data``; missing keys take their defaults."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a table (got {_show(data)})")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown key {_show(unknown[0])}; accepted: {', '.join(sorted(fields))}")
    kwargs = {name: _check(value, hints[name], f"{where}.{name}") for name, value in data.items()}
    try:
        obj = cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError, ArithmeticError) as exc:
        raise ConfigError(f"{where}: {' '.join(str(exc).split())}") from None
    return obj


def to_dict(obj: Any) -> Any:
    """Dataclass -> plain dict (tuples as lists), for JSON results and child configs."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    return obj


def require(cond: bool, where: str, msg: str) -> None:
    """Raise ConfigError(``where: msg``) unless ``cond``."""
    if not cond:
        raise ConfigError(f"{where}: {msg}")


def config_file_cli(prog: str, description: str, cls: type[T], argv: list[str] | None,
                    validate=None) -> T | int:
    """The command line of a child process: ``--config FILE.json`` into dataclass ``cls``.
    Returns the config, or 2 after one clear line on stderr when it is invalid."""
    import argparse
    import json
    import sys
    from pathlib import Path

    ap = argparse.ArgumentParser(prog=prog, description=description)
    ap.add_argument("--config", required=True, help="JSON file with the process config")
    args = ap.parse_args(argv)
    try:
        cfg = from_dict(cls, json.loads(Path(args.config).read_text()), f"{prog} config")
        if validate is not None:
            validate(cfg)
    except (OSError, ValueError, ConfigError) as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    return cfg
