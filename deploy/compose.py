#!/usr/bin/env python3
"""Write a compose file that runs each role of an HF-GAT deployment in its own container.

    python deploy/compose.py --uavs 6 --out deploy/compose.generated.yaml
    python deploy/compose.py --uavs 6 --out deploy/compose.yaml      # the committed default

Every container runs the one image (deploy/Dockerfile) with its role as the command, and
connects over TLS to the Zenoh router service ``router`` (port 7447, published on the
host). Each process gets its own enrolled identity (``hfgat enroll``), mounted read-only
at /id from ``$HFGAT_IDENTITIES/<cn>`` (default ./identities beside the compose file);
the world writes its results to the volume ``$HFGAT_DATA`` (default: the named volume
hfgat-data), each regional server and ledger peer to its own directory in it (the root
file system is read-only). One service per UAV, since each has its own id and identity.

Standard library only; the output is plain YAML (strings are JSON-quoted), and the same
arguments always give the same bytes.
"""

from __future__ import annotations

import argparse
import json
import sys

MAX_UAVS = 2000           # hfgat enroll's limit
SERVERS_PER_REGION = 2    # region-<r>-0 (active) and region-<r>-1 (standby), as enroll makes
ROUTER_PORT = 7447


def check(a: argparse.Namespace) -> None:
    if not 1 <= a.uavs <= MAX_UAVS:
        raise SystemExit(f"compose.py: --uavs: expected 1 to {MAX_UAVS} (got {a.uavs})")
    if not 0 <= a.regions <= a.uavs:
        raise SystemExit(f"compose.py: --regions: expected 0 to the number of UAVs (got {a.regions})")
    if a.ledger_peers and not 4 <= a.ledger_peers <= 10:
        raise SystemExit(f"compose.py: --ledger-peers: expected 0 or 4 to 10 (got {a.ledger_peers})")
    if a.duration <= 0 or a.wait_s < 0:
        raise SystemExit("compose.py: --duration must be > 0 and --wait-s >= 0")


def enroll_command(a: argparse.Namespace) -> list[str]:
    """The `hfgat enroll` arguments whose identities this compose file mounts."""
    return ["enroll", "--run", a.run, "--uavs", str(a.uavs), "--regions", str(a.regions),
            "--ledger-peers", str(a.ledger_peers), "--routers", "1", "--router-hosts", "router", "--out", "/out"]


def _role(cn: str, command: list[str], *, ports: list[str] | None = None, data: bool = False) -> dict:
    connect = [] if command[0] == "router" else ["--connect", f"tls/router:{ROUTER_PORT}"]
    s: dict = {
        "image": "${HFGAT_IMAGE:-hfgat:local}",
        "command": command[:1] + connect + ["--identity", "/id"] + command[1:],
        "hostname": cn,
        "volumes": [f"${{HFGAT_IDENTITIES:-./identities}}/{cn}:/id:ro"]
                   + (["${HFGAT_DATA:-hfgat-data}:/data"] if data else []),
        "read_only": True,
        "tmpfs": ["/tmp"],
        "cap_drop": ["ALL"],
        "security_opt": ["no-new-privileges:true"],
        "stop_signal": "SIGINT",
        "stop_grace_period": "30s",
        "restart": "no",
    }
    if ports:
        s["ports"] = ports
    if command[0] != "router":
        # every container starts at once: a client waits for the router's listener (its
        # Zenoh session does not retry), then execs its role
        s["entrypoint"] = ["/usr/bin/tini", "--", "hfgat-wait-for", f"router:{ROUTER_PORT}", "--timeout", "120",
                           "--", "hfgat"]
        s["depends_on"] = ["router"]
    return s


def compose(a: argparse.Namespace) -> dict:
    check(a)
    mission = ["--scenario", a.scenario, "--duration", _num(a.duration)]   # the same for every process
    services: dict = {
        "router": _role("router-0", ["router", "--listen", f"tls/0.0.0.0:{ROUTER_PORT}"],
                        ports=[f"${{HFGAT_ROUTER_PORT:-{ROUTER_PORT}}}:{ROUTER_PORT}"]),
        # the swarm's size comes from the enrolment; the world starts tick 0 when every
        # enrolled UAV is live, or after --wait-s with those that are
        "world": _role("world", ["world", *mission, "--out", "/data", "--wait-s", _num(a.wait_s)], data=True),
    }
    for r in range(a.regions):
        for k in range(SERVERS_PER_REGION):
            cn = f"region-{r}-{k}"
            services[cn] = _role(cn, ["region", *mission, "--out", f"/data/{cn}", "--region", str(r),
                                      "--index", str(k)], data=True)
    for i in range(a.ledger_peers):
        cn = f"ledger-{i}"
        services[cn] = _role(cn, ["ledger-peer", "--out", f"/data/{cn}", "--index", str(i)], data=True)
    for i in range(a.uavs):
        services[f"uav-{i}"] = _role(f"uav-{i}", ["uav", *mission, "--id", str(i)])
    return {"name": a.project, "services": services, "volumes": {"hfgat-data": {}}}


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else str(x)


def _scalar(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return str(v)
    return json.dumps(str(v))


def _emit(v, indent: int, out: list[str]) -> None:
    pad = "  " * indent
    for k, x in v.items():
        if isinstance(x, dict):
            if x:
                out.append(f"{pad}{k}:")
                _emit(x, indent + 1, out)
            else:
                out.append(f"{pad}{k}: {{}}")
        elif isinstance(x, list):
            if all(not isinstance(e, (dict, list)) for e in x):
                out.append(f"{pad}{k}: [{', '.join(map(_scalar, x))}]")
            else:
                out.append(f"{pad}{k}:")
                out.extend(f"{pad}  - {_scalar(e)}" for e in x)
        else:
            out.append(f"{pad}{k}: {_scalar(x)}")


def render(doc: dict, a: argparse.Namespace) -> str:
    argv = (f"--uavs {a.uavs} --regions {a.regions} --ledger-peers {a.ledger_peers} --run {a.run} "
            f"--scenario {a.scenario} --duration {_num(a.duration)} --wait-s {_num(a.wait_s)}")
    enroll = " ".join(enroll_command(a))
    head = [
        f"# Generated by: python deploy/compose.py {argv}",
        "# (do not edit: run it again)",
        "# An HF-GAT deployment, one container per process, over a TLS Zenoh router. First, once:",
        "#   install -d -o 10001 -g 10001 deploy/identities   # the image's user writes them",
        f"#   podman run --rm -v ./deploy/identities:/out hfgat:local {enroll}",
        "# then: podman-compose -f deploy/compose.yaml up --exit-code-from world  (or docker compose ...);",
        "# it ends with the mission (the router runs until then); down removes the containers.",
        "# Variables: HFGAT_IMAGE, HFGAT_IDENTITIES (enroll's --out on this host), HFGAT_DATA",
        "# (a host path or volume name for the world's results), HFGAT_ROUTER_PORT.",
    ]
    out: list[str] = []
    _emit(doc, 0, out)
    return "\n".join(head + out) + "\n"


def parse(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--uavs", type=int, default=6, help="UAV services (default 6)")
    ap.add_argument("--regions", type=int, default=2, help="regions, two servers each (default 2; 0: none)")
    ap.add_argument("--ledger-peers", type=int, default=4, help="ledger peers: 0 or 4 to 10 (default 4)")
    ap.add_argument("--run", default="edge", help="run name, as given to hfgat enroll (default edge)")
    ap.add_argument("--scenario", default="crossing", help="the world's scenario (default crossing)")
    ap.add_argument("--duration", type=float, default=30, help="mission seconds (default 30)")
    ap.add_argument("--wait-s", type=float, default=120,
                    help="the world starts when all UAVs are live or after this many seconds (default 120)")
    ap.add_argument("--project", default="hfgat", help="compose project name (default hfgat)")
    ap.add_argument("--out", default="-", help="file to write, - for stdout (default)")
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    a = parse(argv)
    text = render(compose(a), a)
    if a.out == "-":
        sys.stdout.write(text)
    else:
        with open(a.out, "w", encoding="utf-8") as f:
            f.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
