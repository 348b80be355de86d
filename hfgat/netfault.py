"""Real network faults on one Linux machine (root): network namespaces joined by veth
pairs as separate test hosts, and nftables ``numgen random`` drops on a receiver's
ingress. (This kernel has no netem; a drop in the sender's output hook would make sends
fail with EPERM, which Zenoh treats as a dead link, so loss is always put on ingress.)

Everything a context manager creates is removed when it exits, also on failure, and
``cleanup_stale`` removes what a killed run left behind (all names carry the prefix
``hfgat``)."""

from __future__ import annotations

import json
import os
import secrets
import shutil
import subprocess
from contextlib import contextmanager
from dataclasses import dataclass

PREFIX = "hfgat"


class NetFaultError(Exception):
    """The fault could not be set up (not root, a tool missing, a command failed)."""


def available() -> str | None:
    """None if namespaces and nftables can be used here, else why not."""
    if os.geteuid() != 0:
        return "needs root (network namespaces and nftables)"
    for tool in ("ip", "nft"):
        if shutil.which(tool) is None:
            return f"needs the {tool!r} command (Debian: apt install iproute2 nftables)"
    return None


def _run(*cmd: str, ns: str | None = None, check: bool = True) -> subprocess.CompletedProcess:
    full = (["ip", "netns", "exec", ns] if ns else []) + list(cmd)
    p = subprocess.run(full, capture_output=True, text=True)
    if check and p.returncode != 0:
        raise NetFaultError(f"{' '.join(full)}: {p.stderr.strip() or p.returncode}")
    return p


def _nft(script: str, ns: str | None = None) -> None:
    full = (["ip", "netns", "exec", ns] if ns else []) + ["nft", "-f", "-"]
    p = subprocess.run(full, input=script, capture_output=True, text=True)
    if p.returncode != 0:
        raise NetFaultError(f"nft: {p.stderr.strip()}")


@contextmanager
def ingress_loss(percent: float, ns: str | None = None, proto: str = "", port: int | None = None):
    """Drop ``percent`` % of the packets arriving (input hook) in namespace ``ns`` (None:
    this one), optionally only ``proto`` (tcp/udp) to or from ``port``."""
    if not 0 <= percent <= 100:
        raise ValueError(f"percent must be in [0, 100] (got {percent})")
    table = f"{PREFIX}_{secrets.token_hex(4)}"
    match = ""
    if proto and port:
        match = f"{proto} dport {port} "
    elif proto:
        match = f"meta l4proto {proto} "
    per_mille = int(round(percent * 10))
    rules = [f"add rule inet {table} input {match}numgen random mod 1000 < {per_mille} counter drop"]
    if proto and port:
        rules.append(f"add rule inet {table} input {proto} sport {port} numgen random mod 1000 < {per_mille} counter drop")
    _nft(f"add table inet {table}\n"
         f"add chain inet {table} input {{ type filter hook input priority 0 ; policy accept ; }}\n"
         + "\n".join(rules) + "\n", ns)
    try:
        yield table
    finally:
        _run("nft", "delete", "table", "inet", table, ns=ns, check=False)


@dataclass(frozen=True)
class Host:
    """A namespace joined to this one by a veth pair: ``addr`` is its address, ``gateway``
    ours (reach this namespace's listeners on it from inside)."""

    ns: str
    addr: str
    gateway: str
    outer: str = ""
    """the veth end in this namespace"""
    inner: str = ""
    """the veth end in the host's namespace"""

    def cmd(self, *argv: str) -> list[str]:
        return ["ip", "netns", "exec", self.ns, *argv]

    def traffic(self) -> dict:
        """Bytes and packets the host sent and received so far (its veth's counters)."""
        p = _run("ip", "-s", "-j", "link", "show", self.outer)
        stats = json.loads(p.stdout)[0]["stats64"]
        # the outer end receives what the host sends
        return {"sent_bytes": stats["rx"]["bytes"], "received_bytes": stats["tx"]["bytes"],
                "sent_packets": stats["rx"]["packets"], "received_packets": stats["tx"]["packets"]}


@contextmanager
def rate_limit(h: Host, kbit: int, burst_kbit: int = 64, latency_ms: int = 100):
    """A token-bucket limit (tbf) of ``kbit`` kbit/s each way on host ``h``'s link, as a
    board's radio link would have; removed on exit."""
    if not 8 <= kbit <= 10_000_000:
        raise ValueError(f"kbit must be in [8, 10000000] (got {kbit})")
    tbf = ["tbf", "rate", f"{kbit}kbit", "burst", f"{burst_kbit}kbit", "latency", f"{latency_ms}ms"]
    _run("tc", "qdisc", "add", "dev", h.outer, "root", *tbf)
    try:
        _run("tc", "qdisc", "add", "dev", h.inner, "root", *tbf, ns=h.ns)
        yield h
    finally:
        _run("tc", "qdisc", "del", "dev", h.outer, "root", check=False)
        _run("tc", "qdisc", "del", "dev", h.inner, "root", ns=h.ns, check=False)


@contextmanager
def host(index: int = 1):
    """A fresh network namespace on 10.77.<index>.0/30, removed on exit."""
    if not 1 <= index <= 250:
        raise ValueError("index must be in [1, 250]")
    tag = secrets.token_hex(3)
    ns, a, b = f"{PREFIX}-{tag}", f"{PREFIX}a{tag}", f"{PREFIX}b{tag}"
    gw, addr = f"10.77.{index}.1", f"10.77.{index}.2"
    made_ns = made_link = False
    try:
        _run("ip", "netns", "add", ns)
        made_ns = True
        _run("ip", "link", "add", a, "type", "veth", "peer", "name", b)
        made_link = True
        _run("ip", "link", "set", b, "netns", ns)
        _run("ip", "addr", "add", f"{gw}/30", "dev", a)
        _run("ip", "link", "set", a, "up")
        _run("ip", "addr", "add", f"{addr}/30", "dev", b, ns=ns)
        _run("ip", "link", "set", b, "up", ns=ns)
        _run("ip", "link", "set", "lo", "up", ns=ns)
        yield Host(ns, addr, gw, a, b)
    finally:
        if made_link:
            _run("ip", "link", "del", a, check=False)
        if made_ns:
            _run("ip", "netns", "del", ns, check=False)


def cleanup_stale() -> list[str]:
    """Remove namespaces, links and nftables tables with the project's prefix (what a
    killed run could leave); the names removed."""
    gone = []
    p = _run("ip", "netns", "list", check=False)
    for line in p.stdout.splitlines():
        name = line.split()[0] if line.strip() else ""
        if name.startswith(f"{PREFIX}-"):
            _run("ip", "netns", "del", name, check=False)
            gone.append(name)
    p = _run("nft", "list", "tables", check=False)
    for line in p.stdout.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[2].startswith(f"{PREFIX}_"):
            _run("nft", "delete", "table", parts[1], parts[2], check=False)
            gone.append(parts[2])
    p = _run("ip", "-o", "link", "show", check=False)
    for line in p.stdout.splitlines():
        name = line.split(":")[1].strip().split("@")[0] if ":" in line else ""
        if name.startswith(f"{PREFIX}a"):
            _run("ip", "link", "del", name, check=False)
            gone.append(name)
    return gone
