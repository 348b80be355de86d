"""A Zenoh router process (a zenoh-python session in mode "router"; no zenohd needed).

``python -m hfgat.router --listen tcp/127.0.0.1:7447 [--connect tcp/...] --run RUN``
"""

from __future__ import annotations

import argparse
import sys

from .errors import ConfigError
from .keys import Keys
from .proc import die_with_parent, install_stop_handlers


def main(listen: list[str], connect: list[str], run: str, ident: int) -> int:
    import zenoh

    from .zconf import router_config

    die_with_parent()
    stop = install_stop_handlers()
    keys = Keys(run)
    with zenoh.open(router_config(listen, connect)) as session:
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
    ap.add_argument("--run", required=True, help="run id")
    ap.add_argument("--id", type=int, default=0, help="router index")
    args = ap.parse_args(argv)
    try:
        Keys(args.run)
    except ConfigError as exc:
        print(f"hfgat.router: {exc}", file=sys.stderr)
        return 2
    return main(args.listen, args.connect, args.run, args.id)


if __name__ == "__main__":
    sys.exit(cli())
