"""The options of ``hfgat run`` (one mission), their defaults (each defined once, where
its meaning lives) and their checks, all made before any process starts."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from agents import DEFAULT_CHECKPOINT, STACKS
from agents.attacks import ATTACKS
from agents.features import EXPERIENCE, POS_WEIGHT
from agents.privacy import POSITION_EPSILON
from fedmath.aggregate import AGGREGATIONS, SERVER_LR, trust_radius_for
from fedmath.privacy import parse_dp

from .errors import ConfigError
from .options import MAX_ROUTERS, check_checkpoint, check_out_dir

CLOCKS = ("lockstep", "realtime")


@dataclass(frozen=True)
class RunOptions:
    scenario: str | None = None
    """scenario name or TOML file (None: the embedded default)"""
    uavs: int | None = None
    duration: float | None = None
    seed: int | None = None
    clock: str = CLOCKS[0]
    avoid: bool = True
    out: str | None = None
    routers: int = 0
    """0: one per 250 UAVs"""
    quiet: bool = False
    figures: bool = True
    start_timeout_s: float = 0.0
    """0: 30 s + 0.3 s per UAV"""
    stack: str = "hfgat"
    """hfgat, geometric, monolithic or orca"""
    privacy_epsilon: float = POSITION_EPSILON
    """layer-1 position privacy of broadcasts, per metre (0: off)"""
    checkpoint: str = ""
    """model checkpoint ("": the one shipped in the package)"""
    overrides: dict | None = None
    """extra scenario overrides (nested tables, as in a TOML file)"""
    fl: bool = True
    """run regional servers and federated learning (hfgat stack)"""
    byzantine: int = 0
    """number of Byzantine UAVs"""
    attack: str = ""
    """their attack (agents.attacks.ATTACKS)"""
    aggregation: str = AGGREGATIONS[0]
    """one of fedmath.aggregate.AGGREGATIONS: trimmed-mean (the paper) or fedavg (baseline)"""
    server_lr: float = SERVER_LR
    """eta of Algorithm 1 (fedmath.aggregate.SERVER_LR)"""
    trust_radius: float | None = None
    """the servers' trust region around the starting federated part (0: none; None: the
    aggregation's default, ``fedmath.aggregate.trust_radius_for``)"""
    dp: str = "adaptive"
    """adaptive, static:<eps> or off"""
    privacy_budget: float = 0.0
    """total epsilon per UAV for its updates (0: no limit)"""
    fl_pos_weight: float = POS_WEIGHT
    """weight of the positives in the UAVs' federated loss: 1 plain BCE (as the shipped
    head was trained); (1 - p) / p (61 for crossing's 1.6 % near misses) balances the
    classes: the optimum's balanced decision is at 0.5, and 4 (1 - p) / p would put it
    at 0.8, where the accuracy is scored (hfgat bench privacy --objective)"""
    fl_experience: int = EXPERIENCE
    """the UAVs' experience for local steps: 0 the last 32 self-labelled windows; N a
    reservoir of N windows sampled over the whole mission, 32 drawn from it per step"""
    ledger_peers: int = 0
    """ledger peer processes (0: none; else 4-10)"""
    ledger_forkers: int = 0
    """of them, Byzantine peers that fork (the last ones by index; fewer than a third)"""
    ledger_sth_interval: float | None = None
    """seconds between a ledger log's co-signed tree heads (None: ``PeerConfig``'s default)"""
    shield: bool = False
    """the safety shield on every UAV of an avoiding stack (``agents.shield``); off here,
    as the paper's experiments and the benchmarks fly, and on by default on the command
    line (``--shield on``)"""
    secure: bool = False
    """enrol every process of the run (``hfgat enroll``, under OUT/identity): mutual TLS on
    every link, the routers' access control, and enrolled keys instead of seed-derived ones"""

    @property
    def learned(self) -> bool:
        """the UAVs run a learned model (and load the checkpoint)"""
        return self.stack in ("hfgat", "monolithic") and self.avoid

    @property
    def server_trust_radius(self) -> float:
        """The trust radius the regional servers get."""
        return trust_radius_for(self.aggregation, self.trust_radius)

    @property
    def checkpoint_path(self) -> Path:
        return Path(self.checkpoint) if self.checkpoint else DEFAULT_CHECKPOINT

    def check(self) -> None:
        """Every option on its own: ConfigError (one line, naming the option and what is
        accepted) for the first that is wrong."""
        if self.clock not in CLOCKS:
            raise ConfigError(f"--clock: expected one of {', '.join(CLOCKS)} (got {self.clock!r})")
        if not 0 <= self.routers <= MAX_ROUTERS:
            raise ConfigError(f"--routers: expected 0 (one per 250 UAVs) to {MAX_ROUTERS} (got {self.routers})")
        if self.stack not in STACKS:
            raise ConfigError(f"--stack: expected one of {', '.join(STACKS)} (got {self.stack!r})")
        if not 0 <= self.privacy_epsilon < math.inf:
            raise ConfigError(f"--privacy-epsilon: expected a finite number >= 0, 0 for off (got {self.privacy_epsilon})")
        ck = self.checkpoint_path
        if self.learned and not ck.is_file():
            raise ConfigError(f"--checkpoint: no model checkpoint at {ck} (train one with hfgat train)")
        if self.byzantine < 0 or (self.uavs is not None and self.byzantine >= max(self.uavs, 1)):
            raise ConfigError(f"--byzantine: expected 0 <= F < the number of UAVs (got {self.byzantine})")
        if self.byzantine and self.attack not in ATTACKS:
            raise ConfigError(f"--attack: expected one of {', '.join(ATTACKS)} with --byzantine (got {self.attack!r})")
        if self.attack and self.attack not in ATTACKS:
            raise ConfigError(f"--attack: expected one of {', '.join(ATTACKS)} (got {self.attack!r})")
        if self.aggregation not in AGGREGATIONS:
            raise ConfigError(f"--aggregation: expected one of {', '.join(AGGREGATIONS)} (got {self.aggregation!r})")
        parse_dp(self.dp)
        if not 0 < self.server_lr <= 10:
            raise ConfigError(f"--server-lr: expected in (0, 10] (got {self.server_lr})")
        if self.trust_radius is not None and not 0 <= self.trust_radius <= 100:
            raise ConfigError(f"--trust-radius: expected 0 (none) to 100 (got {self.trust_radius})")
        if self.ledger_peers and not 4 <= self.ledger_peers <= 10:
            raise ConfigError(f"--ledger-peers: expected 0 or 4 to 10 (got {self.ledger_peers})")
        if self.ledger_forkers and not (self.ledger_peers and 0 < 3 * self.ledger_forkers < self.ledger_peers):
            raise ConfigError(f"--ledger-forkers: expected fewer than a third of --ledger-peers "
                              f"({self.ledger_peers}), got {self.ledger_forkers}")
        if self.ledger_sth_interval is not None and not 0 < self.ledger_sth_interval <= 3600:
            raise ConfigError(f"--ledger-sth-interval: expected more than 0 and at most 3600 seconds "
                              f"(got {self.ledger_sth_interval})")
        if not 0 <= self.privacy_budget < math.inf:
            raise ConfigError(f"--privacy-budget: expected a finite number >= 0, 0 for no limit (got {self.privacy_budget})")
        if not 0 < self.fl_pos_weight <= 1e4:
            raise ConfigError(f"--fl-pos-weight: expected a weight in (0, 10000] (got {self.fl_pos_weight})")
        if self.fl_experience != 0 and not 32 <= self.fl_experience <= 4096:
            raise ConfigError(f"--fl-experience: expected 0 (the last 32 windows) or 32 to 4096 (got {self.fl_experience})")

    def check_for(self, spec) -> None:
        """What needs the scenario (its swarm size), the checkpoint and the output folder:
        checked before any process starts."""
        if self.byzantine >= spec.uavs:
            raise ConfigError(f"--byzantine: expected 0 <= F < {spec.uavs} UAVs (got {self.byzantine})")
        check_out_dir(self.out or "runs")   # the default runs/<time>-<scenario>-<run> is made under runs/
        if self.learned:
            # as the UAVs and regional servers will load it (last: loading torch takes seconds)
            check_checkpoint(self.checkpoint_path)
