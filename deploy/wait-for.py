#!/usr/bin/env python3
"""hfgat-wait-for HOST:PORT [--timeout S] -- COMMAND [ARGS...]

Wait until HOST:PORT accepts TCP connections (the Zenoh router's listener), then replace
this process with COMMAND. In the image as /usr/local/bin/hfgat-wait-for: compose and
Kubernetes start every container at once, and a client whose router is not listening yet
fails at once (its session does not retry). Exit 1 if nothing listens within --timeout.
Standard library only.
"""

from __future__ import annotations

import os
import socket
import sys
import time


def wait(host: str, port: int, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while True:
        try:
            with socket.create_connection((host, port), timeout=1.0):
                return True
        except OSError:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.5)


def main(argv: list[str]) -> int:
    if "--" not in argv or argv.index("--") == 0 or argv.index("--") == len(argv) - 1:
        print(__doc__.strip().splitlines()[0], file=sys.stderr)
        return 2
    cut = argv.index("--")
    opts, command = argv[:cut], argv[cut + 1:]
    timeout = 120.0
    if "--timeout" in opts:
        i = opts.index("--timeout")
        timeout = float(opts[i + 1])
        del opts[i:i + 2]
    if len(opts) != 1 or ":" not in opts[0]:
        print("hfgat-wait-for: expected one HOST:PORT before --", file=sys.stderr)
        return 2
    host, _, port = opts[0].rpartition(":")
    if not wait(host.strip("[]"), int(port), timeout):
        print(f"hfgat-wait-for: nothing listens on {opts[0]} after {timeout:g} s", file=sys.stderr)
        return 1
    os.execvp(command[0], command)
    return 127   # not reached


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
