"""A Zenoh router process (a zenoh-python session in mode "router"; no zenohd needed).

``python -m hfgat.router --listen tcp/127.0.0.1:7447 [--connect tcp/...] --run RUN``, or
with an enrolled identity (``hfgat router``): ``--listen tls/0.0.0.0:7447 --identity
DIR/router-0``, when every link is mutual TLS and the router enforces the deployment's
access control (``hfgat.acl``); the run id is then the deployment's.
"""

from __future__ import annotations

import argparse
import sys

from .errors import ConfigError
from .keys import Keys
from .proc import die_with_parent, install_stop_handlers


def main(listen: list[str], connect: list[str], run: str, ident: int, identity=None, enforce: bool = True) -> int:
    import zenoh

    from .acl import access_control
    from .zconf import router_config

    die_with_parent()
    stop = install_stop_handlers()
    keys = Keys(run)
    acl = access_control(identity.deployment) if identity is not None and enforce else None
    with zenoh.open(router_config(listen, connect, identity=identity, access_control=acl)) as session:
        token = session.liveliness().declare_token(keys.alive("router", ident))
        try:
            while not stop.wait(0.5):
                pass
        finally:
            token.undeclare()
    return 0


def cli(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hfgat.router", description="HF-GAT Zenoh router")
    ap.add_argument("--listen", action="append", required=True, help="endpoint to listen on, e.g. tcp/127.0.0.1:7447")
    ap.add_argument("--connect", action="append", default=[], help="another router to connect to")
    ap.add_argument("--run", help="run id (with --identity: the deployment's)")
    ap.add_argument("--id", type=int, default=0, help="router index (with --identity: its enrolled one)")
    ap.add_argument("--identity", help="this router's directory from hfgat enroll: mutual TLS and access control")
    ap.add_argument("--no-access-control", action="store_true",
                    help="with --identity: mutual TLS only, every member may send anything (to measure what access "
                         "control costs; not for a deployment)")
    args = ap.parse_args(argv)
    return cli_main(args, "hfgat.router")


def cli_main(args, prog: str) -> int:
    """Check the options (one line and 2 when they are bad), then run the router."""
    identity = None
    try:
        if args.identity:
            from .pki import load_identity

            identity = load_identity(args.identity, "router")
            if args.run and args.run != identity.deployment.run:
                raise ConfigError(f"--run {args.run}: the identity is of run {identity.deployment.run!r}")
            args.run, args.id = identity.deployment.run, int(identity.cn.split("-")[1])
            bad = [e for e in list(args.listen) + list(args.connect) if not e.startswith("tls/")]
            if bad:
                raise ConfigError(f"--listen/--connect {bad[0]}: with --identity every endpoint is tls/HOST:PORT")
        if not args.run:
            raise ConfigError("--run: required without --identity")
        Keys(args.run)
    except ConfigError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    return main(args.listen, args.connect, args.run, args.id, identity, not getattr(args, "no_access_control", False))


if __name__ == "__main__":
    sys.exit(cli())
