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
fl/<region>/grad/<uav>     agent -> region  :class:`hfgat.wire.GradUpdate`
fl/<region>/model          region -> agents :class:`hfgat.wire.ModelUpdate`
fl/<region>/threat         region -> agents :class:`hfgat.wire.Threat`
alive/<role>/<id>          liveliness       tokens: readiness and failure detection
report/<common name>       each -> world    :class:`hfgat.wire.Report` (a deployment's
                                            processes' results, at the mission's end)
=========================  ===============  =========================================
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from .errors import ConfigError, WireError

ROOT = "hfgat"
_RUN_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
_CN_RE = re.compile(r"^[a-z]{1,16}(-[0-9]{1,7}){0,2}$")
ROLES = ("world", "uav", "router", "launcher", "region", "ledger", "dht")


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

    @property
    def ctl_stop(self) -> str:
        """the operator's signed stop (``hfgat stop``) to the world"""
        return f"{self.base}/ctl/stop"

    def grad(self, region: int, uav: int) -> str:
        return f"{self.base}/fl/{int(region)}/grad/{int(uav)}"

    def grad_all(self, region: int) -> str:
        return f"{self.base}/fl/{int(region)}/grad/*"

    def model(self, region: int) -> str:
        return f"{self.base}/fl/{int(region)}/model"

    @property
    def model_all(self) -> str:
        """every region's model broadcasts, and the global model's"""
        return f"{self.base}/fl/*/model"

    def threat(self, region: int) -> str:
        return f"{self.base}/fl/{int(region)}/threat"

    def ledger_submit(self, peer: int) -> str:
        """a critical decision (transaction) submitted through one ledger peer"""
        return f"{self.base}/ledger/submit/{peer}"

    def ledger_ordered(self, peer: int | str) -> str:
        """the transactions in consensus order, as one peer publishes them"""
        return f"{self.base}/ledger/ordered/{peer}"

    def ledger_store(self, peer: int) -> str:
        """a UAV's signed critical-event proof, for one peer to log and store"""
        return f"{self.base}/ledger/store/{peer}"

    def ledger_sync(self, peer: int) -> str:
        """push-sync gossip and repair requests for one peer"""
        return f"{self.base}/ledger/sync/{peer}"

    @property
    def ledger_events(self) -> str:
        """relay gossip: each new event, pushed to every peer (every peer listens)"""
        return f"{self.base}/ledger/events"

    def ledger_sth(self, peer: int) -> str:
        """tree-head traffic for one peer: other logs' requests to co-sign their heads (each
        with this witness's consistency proof only), and its witnesses' co-signatures or
        refusals of its own log's heads"""
        return f"{self.base}/ledger/sth/{peer}"

    def dht(self, node_hex: str) -> str:
        """A DHT node's RPC queryable (its 64-hex-digit node id)."""
        return f"{self.base}/dht/{node_hex}"

    @property
    def dht_all(self) -> str:
        """Every DHT node's queryable: one query reaches all (a small network's stores)."""
        return f"{self.base}/dht/*"

    def parse_dht(self, key: str) -> int | None:
        """The node id of a DHT node's key, or None for any other key."""
        ident = key[len(self.base) + 5:] if key.startswith(f"{self.base}/dht/") else ""
        return int(ident, 16) if len(ident) == 64 and all(c in "0123456789abcdef" for c in ident) else None

    def report(self, cn: str) -> str:
        """the results of the process enrolled as ``cn`` (``uav-3``, ``region-0-1``,
        ``ledger-2``) at the end of a deployment's mission; ``hfgat world`` gathers them"""
        if not _CN_RE.match(cn):
            raise ValueError(f"expected an enrolled common name such as uav-3 (got {cn!r})")
        return f"{self.base}/report/{cn}"

    @property
    def report_all(self) -> str:
        return f"{self.base}/report/*"

    def parse_report(self, key: str) -> str | None:
        """The common name of a report's key, or None for any other key."""
        prefix = f"{self.base}/report/"
        cn = key[len(prefix):] if key.startswith(prefix) else ""
        return cn if _CN_RE.match(cn) else None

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

    def parse_grad(self, key: str, region: int) -> int:
        """The UAV id at the end of ``fl/<region>/grad/<uav>``; WireError if the key is foreign."""
        prefix = f"{self.base}/fl/{int(region)}/grad/"
        if not key.startswith(prefix) or not key[len(prefix):].isdigit():
            raise WireError(f"expected a key {prefix}<uav> (got {key!r})")
        return int(key[len(prefix):])

    def parse_uav(self, key: str, kind: str = "act") -> int:
        """The UAV id at the end of ``world/<kind>/<uav>``; WireError if the key is foreign."""
        prefix = f"{self.base}/world/{kind}/"
        if not key.startswith(prefix):
            raise WireError(f"expected a key under {prefix} (got {key!r})")
        tail = key[len(prefix):]
        if not tail.isdigit():
            raise WireError(f"expected a non-negative integer UAV id (got {tail!r})")
        return int(tail)

