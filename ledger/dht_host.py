"""Host several DHT nodes in one process, each on its own Zenoh session (for benchmarks
and tests of larger DHTs than a run's ledger peers): ``python -m ledger.dht_host
--connect EP --run RUN --first 0 --count 16 --seed S [--bootstrap-index 0]``.
Node i's key is derived from the seed and i, so other processes know every node id."""

from __future__ import annotations

import argparse
import hashlib
import sys

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from .dht import DHTNode, DHTParams
from .kademlia import node_id
from hfgat.identity import public_bytes


def node_key(seed: int, i: int) -> Ed25519PrivateKey:
    return Ed25519PrivateKey.from_private_bytes(hashlib.sha256(f"hfgat-dht-node|{seed}|{i}".encode()).digest())


def node_ids(seed: int, count: int) -> list[int]:
    return [node_id(public_bytes(node_key(seed, i))) for i in range(count)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ledger.dht_host", description=__doc__.split("\n")[0])
    ap.add_argument("--connect", required=True)
    ap.add_argument("--run", required=True, help="the run id: keys live under hfgat/<run>")
    ap.add_argument("--first", type=int, required=True)
    ap.add_argument("--count", type=int, required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rpc-timeout-ms", type=float, default=150.0)
    a = ap.parse_args(argv)
    if a.first < 0 or a.count < 1:
        print("dht_host: --first must be >= 0 and --count >= 1", file=sys.stderr)
        return 2
    import zenoh

    from hfgat.errors import ConfigError
    from hfgat.keys import Keys
    from hfgat.proc import die_with_parent, install_stop_handlers
    from hfgat.zconf import client_config

    try:
        keys = Keys(a.run)
    except ConfigError as exc:
        print(f"dht_host: --run: {exc}", file=sys.stderr)
        return 2
    die_with_parent()
    stop = install_stop_handlers()
    sessions = [zenoh.open(client_config([a.connect])) for _ in range(a.count)]
    nodes = [DHTNode(s, keys, node_key(a.seed, a.first + k), DHTParams(rpc_timeout_ms=a.rpc_timeout_ms))
             for k, s in enumerate(sessions)]
    try:
        # join as Kademlia nodes do: through one well-known node (node 0; node 0 itself
        # through node 1), then a lookup of their own id fills their buckets
        ids = node_ids(a.seed, 2)
        for k, nd in enumerate(nodes):
            entry = ids[1] if a.first + k == 0 else ids[0]
            while not stop.is_set() and not nd.bootstrap([entry]):
                stop.wait(0.2)
        tokens = [s.liveliness().declare_token(keys.alive("dht", a.first + k)) for k, s in enumerate(sessions)]
        stop.wait()
        for t in tokens:
            t.undeclare()
    finally:
        for nd in nodes:
            nd.close()
        for s in sessions:
            s.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
