"""Zenoh session configuration shared by every process.

Topology (see DESIGN.md): UAVs, the world and the launcher are *clients* of one or more
router processes on explicit ``tcp/127.0.0.1`` endpoints; multicast scouting is off and
shared memory is off (no /dev/shm segments to leak, and Docker's 64 MB /dev/shm is too
small for it anyway). Ports are chosen free per run.
"""

from __future__ import annotations

import json
import os
import socket
import time

import zenoh

from .errors import RunError


def _base(mode: str) -> "zenoh.Config":
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("transport/shared_memory/enabled", "false")
    return conf


LEAN_RUNTIME = "(rx: (handover: app), acc: (handover: app), app: (worker_threads: 1))"
"""Zenoh's runtime for a process whose work is its Python callbacks (``ZENOH_RUNTIME``):
the receive and accept tasks run on the one application worker instead of handing each
message from a receive thread to an application thread, which saves CPU per message
(docs/design-decisions.md). Zenoh reads the variable when a process opens its first session."""


def lean_runtime() -> None:
    """Use LEAN_RUNTIME in this process unless ``ZENOH_RUNTIME`` is set already (the
    user's choice wins); call before the first ``zenoh.open``."""
    os.environ.setdefault("ZENOH_RUNTIME", LEAN_RUNTIME)


def _secure(conf: "zenoh.Config", identity, listen: bool) -> None:
    """Mutual TLS with ``identity`` (a ``hfgat.pki.Identity``) on every link, and no
    other protocol: a process without the deployment's certificate cannot connect."""
    conf.insert_json5("transport/link/tls", json.dumps(identity.tls(listen)))
    conf.insert_json5("transport/link/protocols", json.dumps(["tls"]))


def client_config(connect: list[str], identity=None) -> "zenoh.Config":
    conf = _base("client")
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if identity is not None:
        _secure(conf, identity, listen=False)
    return conf


def router_config(listen: list[str], connect: list[str] = (), lease_ms: int | None = None, identity=None,
                  access_control: dict | None = None) -> "zenoh.Config":
    """A router's config; with ``identity``, mutual TLS on every link and, with
    ``access_control`` (``hfgat.acl``), Zenoh's access control on what its links send."""
    conf = _base("router")
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if lease_ms is not None:
        conf.insert_json5("transport/link/tx/lease", str(int(lease_ms)))
    if identity is not None:
        _secure(conf, identity, listen=True)
    if access_control is not None:
        conf.insert_json5("access_control", json.dumps(access_control))
    return conf


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free a moment ago (the kernel picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def tcp_endpoint(host: str, port: int, secure: bool = False) -> str:
    """A TCP endpoint, or with ``secure`` the TLS one on the same port."""
    return f"{'tls' if secure else 'tcp'}/{host}:{port}"


def wait_port(host: str, port: int, timeout: float) -> None:
    """Block until something accepts TCP connections on host:port, or raise RunError."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return
        except OSError:
            if time.monotonic() > deadline:
                raise RunError(f"nothing listens on {host}:{port} after {timeout:.0f} s") from None
            time.sleep(0.02)
