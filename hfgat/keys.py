"""Every Zenoh key expression of a run, in one place.

All keys live under ``hfgat/<run>/``. A run id is chosen by the launcher, so parallel
runs (and parallel tests) never see each other's traffic even on one router.

=========================  ===============  =========================================
key                        direction        payload
=========================  ===============  =========================================
world/obs/<uav>            world -> agent   :class:`hfgat.wire.Observation`
world/act/<uav>            agent -> world   :class:`hfgat.wire.Action` (with the UAV's
                                            radio broadcast: the world is the radio)
ctl/start                  launcher -> all  :class:`hfgat.wire.Start`
ctl/progress               world -> launch  :class:`hfgat.wire.Progress`
ctl/done                   world -> launch  :class:`hfgat.wire.Done`
alive/<role>/<id>          liveliness       tokens: readiness and failure detection
=========================  ===============  =========================================
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from .errors import ConfigError, WireError

ROOT = "hfgat"
_RUN_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
ROLES = ("world", "uav", "router", "launcher", "region", "ledger")


@dataclass(frozen=True)
class Keys:
    """Key expressions of one run."""

    run: str

    def __post_init__(self) -> None:
        if not _RUN_RE.match(self.run):
            raise ConfigError(f"run id must match [A-Za-z0-9_-]{{1,64}} (got {self.run!r})")

    @property
    def base(self) -> str:
        return f"{ROOT}/{self.run}"

    def obs(self, uav: int) -> str:
        return f"{self.base}/world/obs/{int(uav)}"

    def act(self, uav: int) -> str:
        return f"{self.base}/world/act/{int(uav)}"

    @property
    def act_all(self) -> str:
        return f"{self.base}/world/act/*"

    @property
    def obs_all(self) -> str:
        return f"{self.base}/world/obs/*"

    @property
    def ctl_start(self) -> str:
        return f"{self.base}/ctl/start"

    @property
    def ctl_progress(self) -> str:
        return f"{self.base}/ctl/progress"

    @property
    def ctl_done(self) -> str:
        return f"{self.base}/ctl/done"

    def alive(self, role: str, ident: int | str) -> str:
        if role not in ROLES:
            raise ValueError(f"role must be one of {ROLES} (got {role!r})")
        return f"{self.base}/alive/{role}/{ident}"

    @property
    def alive_all(self) -> str:
        return f"{self.base}/alive/**"

    def parse_alive(self, key: str) -> tuple[str, str]:
        """``hfgat/<run>/alive/<role>/<id>`` -> (role, id); WireError otherwise."""
        prefix = f"{self.base}/alive/"
        if not key.startswith(prefix):
            raise WireError(f"expected a key under {prefix} (got {key!r})")
        parts = key[len(prefix):].split("/")
        if len(parts) != 2 or parts[0] not in ROLES:
            raise WireError(f"expected alive/<role>/<id> with role in {ROLES} (got {key!r})")
        return parts[0], parts[1]

    def parse_uav(self, key: str, kind: str = "act") -> int:
        """The UAV id at the end of ``world/<kind>/<uav>``; WireError if the key is foreign."""
        prefix = f"{self.base}/world/{kind}/"
        if not key.startswith(prefix):
            raise WireError(f"expected a key under {prefix} (got {key!r})")
        tail = key[len(prefix):]
        if not tail.isdigit():
            raise WireError(f"expected a non-negative integer UAV id (got {tail!r})")
        return int(tail)
