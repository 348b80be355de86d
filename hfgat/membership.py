"""The ledger membership of a run: how many ledger peers, their public keys and the
regions' authority keys. One type, held by every process config that needs it (UAVs,
the world, the regional servers, the ledger peers), so that the launcher builds it once."""

from __future__ import annotations

from dataclasses import dataclass

from .decisions import DecisionStream, decision_stream
from .errors import ConfigError
from .identity import public_keys


@dataclass(frozen=True)
class LedgerMembership:
    peers: int = 0
    """ledger peers of the run (0: no ledger); a UAV sends its critical events to peer
    uav mod this, a regional server submits its decisions to them"""
    peer_keys: tuple[str, ...] = ()
    """the peers' Ed25519 public keys (hex, index order): an ordered decision takes effect
    at a process once f + 1 of them signed it (hfgat.decisions.OrderedQuorum). A ledger
    peer without them derives every member's key from the run seed"""
    authority_keys: tuple[str, ...] = ()
    """per region, the public key its servers sign their decisions with (hex): a decision
    takes effect only if the region it concerns signed it. A ledger peer without them
    takes every decision (benchmarks, deployments whose decisions are not the swarm's)"""

    @property
    def enabled(self) -> bool:
        return self.peers > 0

    def check(self, where: str = "ledger", member: bool = False) -> None:
        """ConfigError (naming ``where``) unless the membership is consistent: one distinct,
        valid key per peer; with a ledger, the peers' and the authorities' keys are required
        by the processes that act on its decisions. ``member``: the config of a ledger peer,
        which may derive the peers' keys and take decisions of any region."""
        if self.peers < 0:
            raise ConfigError(f"{where}.peers: expected 0 or more (got {self.peers})")
        pubs = public_keys(self.peer_keys, f"{where}.peer_keys")
        if pubs and len(pubs) != self.peers:
            raise ConfigError(f"{where}.peer_keys: one public key per ledger peer ({self.peers}), got {len(pubs)}")
        if len(set(pubs)) != len(pubs):
            raise ConfigError(f"{where}.peer_keys: {len(set(pubs))} distinct of {len(pubs)}; every peer needs its own key")
        public_keys(self.authority_keys, f"{where}.authority_keys")
        if self.enabled and not member:
            if not pubs:
                raise ConfigError(f"{where}.peer_keys: the ledger peers' public keys (hex), needed with {where}.peers")
            if not self.authority_keys:
                raise ConfigError(f"{where}.authority_keys: the regions' public keys (hex), needed with {where}.peers")

    def decision_stream(self, base: str) -> DecisionStream | None:
        """Where a process takes the ledger's ordered decisions (None: no ledger);
        ConfigError for an inconsistent membership."""
        if not self.enabled:
            return None
        self.check()
        return decision_stream(base, self.peer_keys, self.authority_keys)
