"""The region rule, one place for every process: UAV ``u`` of a swarm of ``n`` belongs to
region ``u // size``; a region's first coordinator is its lowest id (the ledger may order
another once that one's process is gone)."""

from __future__ import annotations


def region_of(uav: int, size: int) -> int:
    return int(uav) // size


def region_count(n: int, size: int) -> int:
    return (n + size - 1) // size


def members(region: int, n: int, size: int) -> list[int]:
    """The UAV ids of ``region`` in a swarm of ``n``."""
    return list(range(region * size, min(n, (region + 1) * size)))


def first_coordinator(region: int, size: int) -> int:
    return region * size
