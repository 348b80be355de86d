"""UAV agent processes: one OS process per UAV, forked from a server that preloaded
torch and zenoh; the per-tick loop observation -> decision -> action + broadcast."""

from pathlib import Path

STACKS = ("hfgat", "geometric", "monolithic", "orca")
"""the decision stacks a UAV can fly (here, not in agents.agent, so that command lines
are checked without loading torch)"""
DEFAULT_CHECKPOINT = Path(__file__).parent / "models" / "hfgat.pt"
