"""Checks of what a command line names, made before any process starts: numbers, the
output folder and the model checkpoint. Each failure is a :class:`ConfigError` of one line
that names the option, the problem and what is accepted (the CLI prints it, exits 2)."""

from __future__ import annotations

import argparse
import hashlib
import math
import os
import secrets
import stat
import zipfile
from pathlib import Path

from .errors import ConfigError

MAX_ROUTERS = 16
"""Zenoh routers one run may start: the default is one per 250 UAVs, so 8 for the largest
swarm a run accepts (``sim_world.spec.MAX_UAVS``); twice that is still a few processes."""

MAX_CHECKPOINT_BYTES = 64 << 20
"""a model checkpoint larger than this is not one ``hfgat train`` writes (the shipped one
is about 50 KB), and is not loaded"""

CHECKPOINT_SIZES = (1, 1024)
"""accepted range of a checkpoint's layer sizes (hidden, d_k) and window: checked before
a model of that size is built, so that a crafted file cannot make the launcher allocate
without bound (the shipped model has hidden 32, d_k 16, window 8)"""

ACCEPTED_CHECKPOINT = "expected a model checkpoint as hfgat train writes it"


def one_line(exc: BaseException, limit: int = 160) -> str:
    """An exception's message on one line (torch's can span several), shortened."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."


def finite_float(text: str) -> float:
    """argparse ``type`` of a float option: a finite number (not nan, inf or 1e999)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid float value: {text!r}") from None   # argparse's own words
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number (got {text!r})")
    return value


def check_number(value, opt: str, lo: float, hi: float, *, lo_open: bool = False, what: str = "") -> float:
    """``value`` as a finite number in [lo, hi] (or (lo, hi] with ``lo_open``), else a
    ConfigError naming ``opt`` and the range. Also rejects nan, which fails every test."""
    ok = (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
          and (lo < value if lo_open else lo <= value) and value <= hi)
    if not ok:
        rng = f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"
        raise ConfigError(f"{opt}: expected {what or 'a finite number'} in {rng} (got {value!r})")
    return float(value)


def check_int(value, opt: str, lo: int, hi: int, what: str = "an integer") -> int:
    """``value`` as an integer in [lo, hi], else a ConfigError naming ``opt``."""
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ConfigError(f"{opt}: expected {what} from {lo} to {hi} (got {value!r})")
    return value


def _probe_dir(d: Path) -> None:
    """Create and remove a fresh entry in the existing directory ``d`` (OSError if it
    cannot be written). Only what this call created is removed."""
    probe = d / f".hfgat-probe-{os.getpid()}-{secrets.token_hex(4)}"
    os.mkdir(probe)
    os.rmdir(probe)


def check_out_dir(path, opt: str = "--out") -> None:
    """That ``path`` is a directory this process can write, or one it can create: an
    existing one must be a writable directory; else its nearest existing ancestor must be
    a directory in which a new entry can be made. Nothing is left behind (a probe is
    removed at once), and the directory itself is not created."""
    p = Path(path)
    accepted = "expected a directory that exists or can be created, and can be written"
    try:
        if p.exists():
            if not p.is_dir():
                raise ConfigError(f"{opt}: {p} exists and is not a directory; {accepted}")
            _probe_dir(p)
            return
        if os.path.lexists(p):
            raise ConfigError(f"{opt}: {p} is a broken symbolic link; {accepted}")
        missing = [p.name]
        for a in p.parents:
            if a.exists():
                break
            if os.path.lexists(a):
                raise ConfigError(f"{opt}: {a} is a broken symbolic link; {accepted}")
            missing.append(a.name)
        else:
            a = Path(".")
        if not a.is_dir():
            raise ConfigError(f"{opt}: {a} is not a directory, so {p} cannot be created; {accepted}")
        try:
            limit = os.pathconf(a, "PC_NAME_MAX")
        except (OSError, ValueError):
            limit = 255
        long = [m for m in missing if len(os.fsencode(m)) > limit]
        if long:
            raise ConfigError(f"{opt}: the name {long[0][:40]!r}... is longer than {limit} bytes; {accepted}")
        _probe_dir(a)
    except ConfigError:
        raise
    except (OSError, ValueError) as exc:
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else one_line(exc)
        raise ConfigError(f"{opt}: cannot create or write {p} ({why}); {accepted}") from None


def _checkpoint_structure(ck) -> str | None:
    """What is wrong with a loaded checkpoint's structure (None: nothing), checked before
    a model is built from it."""
    import dataclasses

    import torch

    from agents.tgat import TGATConfig

    if not isinstance(ck, dict):
        return f"holds a {type(ck).__name__}, not a dict"
    for key in ("local", "regional", "state"):
        if not isinstance(ck.get(key), dict):
            return f"no {key!r} table"
    fields = {f.name: f.type for f in dataclasses.fields(TGATConfig)}
    for layer in ("local", "regional"):
        cfg = ck[layer]
        if set(cfg) != set(fields):
            return f"{layer}: expected the keys {', '.join(sorted(fields))} (got {', '.join(sorted(map(str, cfg)))})"
        for name, value in cfg.items():
            if name in ("hidden", "d_k", "window"):
                lo, hi = CHECKPOINT_SIZES
                if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
                    return f"{layer}.{name}: expected an integer from {lo} to {hi} (got {value!r})"
            elif (isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value)
                  or value <= 0):
                return f"{layer}.{name}: expected a positive finite number (got {value!r})"
    if not all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in ck["state"].items()):
        return "state: expected a table of named tensors"
    bad = [k for k, v in ck["state"].items() if v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if bad:
        return f"state: {bad[0]} holds nan or inf weights"
    if "meta" in ck and not isinstance(ck["meta"], dict):
        return "meta: expected a table"
    if "policy" in ck and not isinstance(ck["policy"], bool):
        return "policy: expected true or false"
    return None


def _is_shipped(p: Path) -> bool:
    """Is ``p`` the checkpoint that ships with the package, unchanged? Its SHA-256 is kept
    beside it (``hfgat.pt.sha256``; a test checks the two agree), so that every run need
    not load torch only to check it again."""
    from agents import DEFAULT_CHECKPOINT

    try:
        if p.resolve() != DEFAULT_CHECKPOINT.resolve():
            return False
        want = DEFAULT_CHECKPOINT.with_name(DEFAULT_CHECKPOINT.name + ".sha256").read_text().split()[0]
        return hashlib.sha256(p.read_bytes()).hexdigest() == want
    except (OSError, IndexError):
        return False


def check_checkpoint(path, opt: str = "--checkpoint") -> None:
    """Load the checkpoint at ``path`` the way the UAVs and regional servers do
    (``HFGATModel.load``), after checking its size and structure, and run each layer once
    on inputs of the agents' shapes; any failure is one ConfigError line."""
    p = Path(path)
    try:
        st = p.stat()
    except OSError as exc:
        raise ConfigError(f"{opt}: cannot read {p} ({exc.strerror}); {ACCEPTED_CHECKPOINT} "
                          "(train one with hfgat train)") from None
    if not stat.S_ISREG(st.st_mode):
        raise ConfigError(f"{opt}: {p} is not a file; {ACCEPTED_CHECKPOINT}")
    if st.st_size > MAX_CHECKPOINT_BYTES:
        raise ConfigError(f"{opt}: {p} is {st.st_size} bytes, more than {MAX_CHECKPOINT_BYTES}; "
                          f"{ACCEPTED_CHECKPOINT}")
    if _is_shipped(p):
        return
    import torch

    from agents.features import N_FEATURES, N_OWN
    from agents.tgat import HFGATModel

    if not zipfile.is_zipfile(p):
        raise ConfigError(f"{opt}: {p} is not a torch checkpoint (torch.save writes a zip archive; this is not "
                          f"one, or is truncated); {ACCEPTED_CHECKPOINT}")
    try:
        ck = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - whatever a damaged file makes torch raise
        why = "it holds more than tensors and tables" if "Weights only load failed" in str(exc) else one_line(exc)
        raise ConfigError(f"{opt}: {p} does not load as a weights-only checkpoint ({type(exc).__name__}: {why}); "
                          f"{ACCEPTED_CHECKPOINT}") from None
    problem = _checkpoint_structure(ck)
    if problem:
        raise ConfigError(f"{opt}: {p}: {problem}; {ACCEPTED_CHECKPOINT}")
    try:
        model, _ = HFGATModel.load(p)
        with torch.inference_mode():
            for block in (model.local, model.regional):
                n = 2
                risk, alpha, context = block(torch.zeros(1, n, block.cfg.window, N_FEATURES), torch.zeros(1, N_OWN),
                                             torch.ones(1, n, dtype=torch.bool))
                if risk.shape != (1, n) or alpha.shape != (1, n) or not bool(torch.isfinite(risk).all()):
                    raise ValueError(f"a layer gives risks of shape {tuple(risk.shape)} for {n} neighbours")
    except Exception as exc:  # noqa: BLE001 - a wrong shape, key or type in a crafted file
        raise ConfigError(f"{opt}: {p} is not a usable model ({one_line(exc)}); {ACCEPTED_CHECKPOINT}") from None
