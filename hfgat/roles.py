"""One process per command, for swarms whose processes run on several hosts: ``hfgat
enroll``, ``router``, ``world``, ``uav``, ``region`` and ``ledger-peer`` (and
``ledger-keys``). ``hfgat run`` builds its processes' configs with the same functions
(``agent_config``, ``server_config``), so a process started alone is configured as one
the launcher starts.

With ``--identity DIR`` (one process's directory from ``hfgat enroll``) a process takes
the run id, the swarm's size, the ledger's membership and its keys from its enrolment
and speaks only mutual TLS; the routers then enforce the deployment's access control.
"""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path

from .errors import ConfigError
from .options import check_int, check_number, check_out_dir, finite_float
from .run_options import RunOptions

SPEED_LIMIT_FACTOR = 1.25
"""the speed limit UAVs prove at critical events, times the airframe's speed cap"""


# ------------------------------------------------------------ configs shared with the launcher
def agent_config(spec, opts: RunOptions, uav: int, run: str, connect: tuple[str, ...], ledger, identity: str = "",
                 byzantine: frozenset[int] = frozenset(), scenario=None):
    """UAV ``uav``'s AgentConfig in a mission of ``spec`` run with ``opts`` (``scenario``:
    ``spec.build()``, when the caller has it already)."""
    from agents.agent import AgentConfig
    from agents.controller import ControllerParams
    from .regions import members, region_of

    sc, rs, n = scenario or spec.build(), spec.world.region_size, spec.uavs
    mates = members(region_of(uav, rs), n, rs)
    return AgentConfig(run=run, uav=uav, connect=tuple(connect), seed=spec.seed, identity=identity,
                       boxes=tuple(tuple(float(v) for v in b) for b in sc.boxes),
                       controller=ControllerParams(cruise_speed=sc.cruise_speed, v_max=spec.dynamics.v_max,
                                                   planar=sc.planar),
                       avoid=opts.avoid, stack=opts.stack, n_uavs=n, region_size=rs,
                       privacy_epsilon=opts.privacy_epsilon, checkpoint=opts.checkpoint,
                       decision_dt=1.0 / spec.world.decision_hz, fl=opts.fl and opts.stack == "hfgat" and opts.avoid,
                       dp=opts.dp, privacy_budget=opts.privacy_budget, attack=opts.attack if uav in byzantine else "",
                       byzantine_in_region=sum(1 for u in mates if u in byzantine), region_members=len(mates),
                       ledger=ledger, altitude_cap_m=spec.world.altitude_cap_m,
                       geofence_margin_m=spec.world.geofence_margin_m,
                       speed_limit_m_s=SPEED_LIMIT_FACTOR * spec.dynamics.v_max,
                       fl_pos_weight=opts.fl_pos_weight, fl_experience=opts.fl_experience, shield=opts.shield)


def initial_head(checkpoint: str) -> list[float]:
    """The federated head's weights in ``checkpoint`` (the shipped one if ""): the
    regional servers' starting model, the last layer of the policy's danger network (of
    layer 1's risk head in a checkpoint without a policy), as ``HFGATModel.load`` gives
    them. Read without torch (``agents.ptfile``)."""
    import numpy as np

    from agents import DEFAULT_CHECKPOINT
    from agents.ptfile import CheckpointError, read_checkpoint

    path = checkpoint or DEFAULT_CHECKPOINT
    try:
        ck = read_checkpoint(path)
        state = ck["state"]
        part = "policy.danger" if ck.get("policy") is True else "local.head"
        last = max(int(k.split(".")[2]) for k in state if k.startswith(part + ".") and k.endswith(".weight"))
        w, b = (np.asarray(state[f"{part}.{last}.{name}"], np.float32) for name in ("weight", "bias"))
    except (CheckpointError, KeyError, ValueError, TypeError, AttributeError, IndexError):
        # what the reader cannot take (another tensor type or layout) torch reads, or rejects
        from agents.tgat import HFGATModel

        model, _ = HFGATModel.load(path)
        head = model.policy.danger[-1] if model.policy is not None else model.local.head[-1]
        return [float(v) for v in list(head.weight.detach().ravel()) + list(head.bias.detach().ravel())]
    return [float(v) for v in np.concatenate([w.ravel(), b.ravel()])]


def server_config(spec, opts: RunOptions, region: int, index: int, run: str, connect: list[str], ledger,
                  theta0: list[float], out: str, control_pub: str, identity: str = "") -> dict:
    """Regional server (``region``, ``index``)'s config as a dict (a JSON file)."""
    from .config import to_dict
    from .regions import members, region_count

    rs = spec.world.region_size
    cfg = {"run": run, "connect": list(connect), "region": region, "index": index,
           "members": members(region, spec.uavs, rs), "theta0": theta0, "out": out,
           "aggregation": opts.aggregation, "dp": opts.dp, "eta": opts.server_lr,
           "trust_radius": opts.server_trust_radius,
           "regions": region_count(spec.uavs, rs), "ledger": to_dict(ledger), "seed": spec.seed,
           "control_pub": control_pub, "identity": identity}
    if identity:
        cfg["authority_key_file"] = str(Path(identity) / "authority.pem")
    return cfg


def enrolled_membership(dep):
    """The ledger membership an enrolled deployment's processes act on."""
    from .membership import LedgerMembership

    if not dep.ledger_peers:
        return LedgerMembership()
    return LedgerMembership(dep.ledger_peers, tuple(dep.peer_keys()), dep.authorities)


# ------------------------------------------------------------ command lines
def add_parsers(sub) -> None:
    en = sub.add_parser("enroll", help="a deployment CA and one identity (X.509 certificate, Ed25519 key) per process")
    en.add_argument("--run", default="swarm", help="the deployment's run id (default swarm)")
    en.add_argument("--uavs", type=int, required=True)
    en.add_argument("--regions", type=int, default=0, help="regions with two regional servers each")
    en.add_argument("--ledger-peers", type=int, default=0, help="0 or 4-10")
    en.add_argument("--routers", type=int, default=1)
    en.add_argument("--router-hosts", default="127.0.0.1,localhost",
                    help="comma-separated IP addresses or DNS names the routers are reached at (in their certificates)")
    en.add_argument("--out", required=True, help="a new directory: ca/ (keep it), and one directory per process")
    ro = sub.add_parser("router", help="a Zenoh router (with --identity: mutual TLS and access control)")
    ro.add_argument("--listen", action="append", required=True, help="endpoint, e.g. tls/0.0.0.0:7447")
    ro.add_argument("--connect", action="append", default=[], help="another router's endpoint")
    ro.add_argument("--identity", help="this router's directory from hfgat enroll")
    ro.add_argument("--run", help="run id (without --identity)")
    ro.add_argument("--id", type=int, default=0, help="router index (without --identity)")
    ro.add_argument("--no-access-control", action="store_true",
                    help="with --identity: mutual TLS only (to measure what access control costs; not for a deployment)")
    lp = sub.add_parser("ledger-peer", help="run one ledger peer (e.g. on another host)")
    lp.add_argument("--run", help="run id (key-expression root; with --identity: the deployment's)")
    lp.add_argument("--connect", action="append", required=True, help="Zenoh router endpoint, e.g. tcp/10.0.0.2:7447")
    lp.add_argument("--index", type=int, required=True, help="this peer's index in the membership")
    lp.add_argument("--peers", type=int, help="number of members (4-10; with --identity: the deployment's)")
    lp.add_argument("--identity", default="", help="this peer's directory from hfgat enroll: mutual TLS, its enrolled "
                                                   "key, and the members', UAVs' and regions' keys of the deployment")
    lp.add_argument("--seed", type=int, default=0, help="run seed (the members' identities)")
    lp.add_argument("--gossip-ms", type=finite_float, default=1000.0,
                    help="gossip period while idle (default 1000, as in runs)")
    lp.add_argument("--busy-gossip-ms", type=finite_float, default=5.0,
                    help="gossip period while a decision waits for its order (default 5, as in runs)")
    lp.add_argument("--gossip", default="relay", help="relay (default) or push (the baseline gossip)")
    lp.add_argument("--relay-stall-ms", type=finite_float, default=10.0,
                    help="relay: a busy peer that hears no event this long (x 1-2) bridges the chain")
    lp.add_argument("--sth-interval-s", type=finite_float, default=None,
                    help="seconds between this log's co-signed tree heads (default 1, as in runs)")
    lp.add_argument("--out", default="", help="directory for the peer's results at exit")
    lp.add_argument("--key-file", default="", help="this peer's Ed25519 private key (hfgat ledger-keys); default: "
                                                   "derived from --seed, which lets whoever knows the seed sign as any peer")
    lp.add_argument("--members", default="", help="with --key-file: JSON list of every member's public key (hex, "
                                                  "index order), e.g. the members.json of hfgat ledger-keys")
    lp.add_argument("--uav-keys", default="", help="JSON list of the UAVs' public keys (hex, by UAV id): a critical "
                                                   "event is taken only if signed by its UAV's (hfgat run writes "
                                                   "ledger/uavs.json); default: any key")
    lp.add_argument("--authority-keys", default="", help="JSON list of the regions' public keys (hex): a decision is "
                                                         "taken only if its region signed it; default: any decision")
    lk = sub.add_parser("ledger-keys", help="make the Ed25519 keys of a ledger membership (for peers on several hosts)")
    lk.add_argument("--peers", type=int, required=True, help="number of members (4-10)")
    lk.add_argument("--out", required=True, help="directory for peer<I>.pem (mode 600) and members.json")
    st = sub.add_parser("stop", help="as the operator, stop a deployment's mission (the world ends it and says done)")
    st.add_argument("--connect", action="append", required=True, help="router endpoint, e.g. tls/10.0.0.2:7447")
    st.add_argument("--identity", required=True, help="the operator's directory from hfgat enroll")
    st.add_argument("--timeout-s", type=finite_float, default=30.0, help="how long to look for the world")
    for name, what in (("world", "the world: dynamics, sensing, radio; starts once the UAVs are live"),
                       ("uav", "one UAV process"), ("region", "one regional server")):
        p = sub.add_parser(name, help=what)
        p.add_argument("--connect", action="append", required=True, help="router endpoint, e.g. tls/10.0.0.2:7447")
        p.add_argument("--identity", required=True, help="this process's directory from hfgat enroll")
        p.add_argument("--scenario", default="swap", help="scenario name or .toml file (the same for every process)")
        p.add_argument("--duration", type=finite_float, help="mission time limit, simulated seconds")
        p.add_argument("--seed", type=int, help="root seed (the same for every process)")
        p.add_argument("--out", default="", help="directory for this process's results")
        if name == "world":
            p.add_argument("--clock", default="lockstep", choices=["realtime", "lockstep"])
            p.add_argument("--wait-s", type=finite_float, default=120.0,
                           help="start when every enrolled UAV is live, or after this many seconds with those that are")
            p.add_argument("--collect-s", type=finite_float, default=30.0,
                           help="after the mission, wait this long at most for the reports of the UAVs, servers and "
                                "ledger peers it saw live (default 30)")
        if name == "uav":
            p.add_argument("--id", type=int, required=True, help="this UAV's id (its identity's)")
            p.add_argument("--stack", default="hfgat", choices=["hfgat", "geometric", "monolithic", "orca"])
            p.add_argument("--shield", default="on", choices=["on", "off"],
                           help="the safety shield: override only a command that would come within 2 m of another "
                                "UAV or 1 m of an obstacle within 1 s (default on)")
        if name == "region":
            p.add_argument("--region", type=int, required=True)
            p.add_argument("--index", type=int, required=True, help="0 or 1: the region's two servers")
        if name in ("uav", "region"):
            p.add_argument("--no-fl", action="store_true", help="no federated learning (the same for every process)")


def _spec(a, uavs: int):
    from sim_world import spec as world_spec

    over = {"uavs": uavs, **({"duration": a.duration} if a.duration is not None else {}),
            **({"seed": a.seed} if a.seed is not None else {})}
    return world_spec.load(a.scenario, over)


def _identity(a, role: str, cn: str | None = None):
    from .pki import load_identity

    return load_identity(a.identity, role, cn)


def cmd_enroll(a) -> int:
    from .enroll import enroll

    hosts = tuple(h.strip() for h in a.router_hosts.split(",") if h.strip())
    dep = enroll(a.out, a.run, a.uavs, a.regions, a.ledger_peers, a.routers, hosts)
    print(f"enrolled run {dep.run}: {len(dep.members)} identities in {a.out} (copy each process its own "
          f"directory; keep {Path(a.out) / 'ca'} on this machine)")
    return 0


def cmd_router(a) -> int:
    from .router import cli_main

    return cli_main(a, "hfgat router")


def cmd_world(a) -> int:
    from sim_world.process import WorldConfig, validate_config

    ident = _identity(a, "world", "world")
    dep = ident.deployment
    spec = _spec(a, dep.uavs)
    out = a.out or "world-results"
    check_out_dir(out)
    check_number(a.wait_s, "--wait-s", 0, 86400, lo_open=True, what="seconds")
    check_number(a.collect_s, "--collect-s", 0, 3600, what="seconds")
    # the world signs progress and done with its enrolled key; the servers check them against it
    cfg = WorldConfig(run=dep.run, connect=tuple(a.connect), spec=spec.to_dict(), out=out, clock=a.clock,
                      ledger=enrolled_membership(dep), identity=a.identity, self_start_s=a.wait_s,
                      operator_pub=dep.members.get("operator", ""),
                      control_key=ident.control_key().private_hex)
    validate_config(cfg)
    return _world_and_results(a, cfg, ident, spec, Path(out))


def _world_and_results(a, cfg, ident, spec, out: Path) -> int:
    """Run the world, then gather the deployment's reports into ``out/results.json``."""
    import time

    import zenoh

    from sim_world.process import main

    from . import results
    from .collect import Collector, write_results
    from .keys import Keys
    from .zconf import client_config

    t0 = time.monotonic()
    with zenoh.open(client_config(list(a.connect), ident)) as session:
        col = Collector(session, Keys(cfg.run), ident.deployment)
        try:
            code = main(cfg)
            if code != 0 or not (out / "world_results.json").exists():
                return code
            print(f"world: gathering the reports of {len(col.seen)} members (up to {a.collect_s:g} s)",
                  file=sys.stderr, flush=True)
            col.wait(a.collect_s)
            res = write_results(out, col, _opts(a), spec, time.monotonic() - t0)
        finally:
            col.close()
    rep = res["reports"]
    for line in results.summary_lines(res):
        print(line)
    print(f"reports {rep['received']} of {rep['members_seen_live']} members seen live"
          f"{'; missing ' + ', '.join(rep['missing']) if rep['missing'] else ''}; results in {out / 'results.json'}")
    return code


def _opts(a) -> RunOptions:
    opts = RunOptions(a.scenario, fl=not getattr(a, "no_fl", False), stack=getattr(a, "stack", "hfgat"),
                      shield=getattr(a, "shield", "on") == "on")
    opts.check()
    return opts


def cmd_uav(a) -> int:
    from .pki import uav_cn

    ident = _identity(a, "uav", uav_cn(a.id))
    dep = ident.deployment
    check_int(a.id, "--id", 0, dep.uavs - 1, "a UAV id of the deployment")
    from agents.agent import main       # torch: only once the command line is good
    cfg = agent_config(_spec(a, dep.uavs), _opts(a), a.id, dep.run, tuple(a.connect), enrolled_membership(dep),
                       identity=a.identity)
    return main(replace(cfg, control_pub=dep.members["world"], report=True))


def cmd_region(a) -> int:
    from regional_server.server import ServerConfig, main, validate_config

    from .config import from_dict
    from .pki import region_cn

    ident = _identity(a, "region", region_cn(a.region, a.index))
    dep = ident.deployment
    opts = _opts(a)
    spec = _spec(a, dep.uavs)
    out = a.out or "region-results"
    check_out_dir(out)
    cfg = server_config(spec, opts, a.region, a.index, dep.run, a.connect, enrolled_membership(dep),
                        initial_head(opts.checkpoint), out, dep.members["world"], identity=a.identity)
    cfg["exit_at_done"] = cfg["report"] = True
    cfg = from_dict(ServerConfig, cfg, "region")
    validate_config(cfg)
    return main(cfg)


def cmd_stop(a) -> int:
    """Put the operator's signed stop once the world listens; 1 if no world is heard."""
    import time

    import zenoh

    from . import wire
    from .keys import Keys
    from .zconf import client_config

    ident = _identity(a, "operator", "operator")
    check_number(a.timeout_s, "--timeout-s", 0, 3600, lo_open=True, what="seconds")
    keys = Keys(ident.deployment.run)
    key = ident.control_key()
    with zenoh.open(client_config(list(a.connect), ident)) as s:
        pub = s.declare_publisher(keys.ctl_stop, congestion_control=zenoh.CongestionControl.BLOCK)
        end = time.monotonic() + a.timeout_s
        while not pub.matching_status.matching and time.monotonic() < end:
            time.sleep(0.05)
        if not pub.matching_status.matching:
            print(f"hfgat stop: no world of run {keys.run} listens within {a.timeout_s:g} s", flush=True)
            return 1
        pub.put(wire.encode(wire.Done("operator", "stopped", ""), key))
        time.sleep(0.2)
    print(f"hfgat stop: stop sent to the world of run {keys.run}")
    return 0


def cmd_ledger_peer(a) -> int:
    from ledger.peer import PeerConfig, main as peer_main, validate_config
    from sim_world.spec import MAX_SEED

    from .identity import key_list_file
    from .keys import Keys
    from .membership import LedgerMembership

    if a.identity:
        _enrolled_peer(a)
    if not a.run or not a.peers:
        raise ConfigError("--run and --peers: required without --identity")
    Keys(a.run)
    if a.gossip_ms <= 0 or a.busy_gossip_ms <= 0:
        raise ConfigError(f"--gossip-ms and --busy-gossip-ms: expected > 0 (got {a.gossip_ms}, {a.busy_gossip_ms})")
    for opt in ("gossip_ms", "busy_gossip_ms", "relay_stall_ms"):
        # a period beyond an hour is no gossip at all (and sleeps of 1e300 s overflow)
        check_number(getattr(a, opt), "--" + opt.replace("_", "-"), 0, 3_600_000, lo_open=True, what="milliseconds")
    check_int(a.seed, "--seed", 0, MAX_SEED, "a seed")
    if a.out:
        check_out_dir(a.out)
    ledger = LedgerMembership(a.peers, key_list_file(a.members, "--members") if a.members else (),
                              key_list_file(a.authority_keys, "--authority-keys") if a.authority_keys else ())
    cfg = PeerConfig(a.run, tuple(a.connect), a.index, ledger, a.seed, a.gossip_ms, a.busy_gossip_ms, a.out,
                     gossip=a.gossip, relay_stall_ms=a.relay_stall_ms, key_file=a.key_file, uav_keys=a.uav_keys,
                     identity=a.identity, control_pub=getattr(a, "control_pub", ""), report=bool(a.identity),
                     **({} if a.sth_interval_s is None else {"sth_interval_s": a.sth_interval_s}))
    validate_config(cfg)
    return peer_main(cfg)


def cmd_ledger_keys(a) -> int:
    """Fresh keys for a membership: each peer's private key in its own file (PEM, readable
    by its owner only), every public key in members.json (what the peers' --members, the
    processes' ledger.peer_keys and hfgat audit --peers take)."""
    import os

    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
    from cryptography.hazmat.primitives.serialization import Encoding, NoEncryption, PrivateFormat

    from .identity import public_bytes

    if not 4 <= a.peers <= 10:
        raise ConfigError(f"--peers: expected 4 to 10 (got {a.peers})")
    out = Path(a.out)
    check_out_dir(out)
    if any((out / f"peer{i}.pem").exists() for i in range(a.peers)):
        raise ConfigError(f"--out: {out} already holds peer keys; not overwritten")
    out.mkdir(parents=True, exist_ok=True)
    pubs = []
    for i in range(a.peers):
        key = Ed25519PrivateKey.generate()
        fd = os.open(out / f"peer{i}.pem", os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(key.private_bytes(Encoding.PEM, PrivateFormat.PKCS8, NoEncryption()))
        pubs.append(public_bytes(key).hex())
    (out / "members.json").write_text(json.dumps(pubs, indent=1) + "\n")
    print(f"{a.peers} peer keys in {out} (peer0.pem .. peer{a.peers - 1}.pem), public keys in {out / 'members.json'}")
    return 0


def _enrolled_peer(a) -> None:
    """Fill a ledger peer's options from its enrolment (``--identity``): the run, the
    members, its key and the UAVs' and regions' keys (the latter two into files beside
    its results, as a local run writes them)."""
    import tempfile

    ident = _identity(a, "ledger")
    dep = ident.deployment
    index = int(ident.cn.split("-")[1])
    if a.index != index:
        raise ConfigError(f"--index {a.index}: the identity is {ident.cn}")
    given = {"--run": (a.run, dep.run), "--peers": (a.peers, dep.ledger_peers)}
    for opt, (mine, theirs) in given.items():
        if mine not in (None, theirs):
            raise ConfigError(f"{opt} {mine}: the deployment's is {theirs}")
    keys = Path(a.out or tempfile.mkdtemp(prefix="hfgat-peer-"))
    keys.mkdir(parents=True, exist_ok=True)
    for name, values in (("members.json", dep.peer_keys()), ("uavs.json", dep.uav_keys()),
                         ("authorities.json", list(dep.authorities))):
        (keys / name).write_text(json.dumps(values))
    # it ends with the mission, on the world's signed done, and reports its results to the world
    a.run, a.peers, a.key_file, a.control_pub = dep.run, dep.ledger_peers, str(ident.key_path), dep.members["world"]
    a.members, a.uav_keys = str(keys / "members.json"), str(keys / "uavs.json")
    a.authority_keys = str(keys / "authorities.json") if dep.authorities else a.authority_keys


COMMANDS = {"enroll": cmd_enroll, "stop": cmd_stop, "ledger-peer": cmd_ledger_peer, "ledger-keys": cmd_ledger_keys, "router": cmd_router, "world": cmd_world, "uav": cmd_uav, "region": cmd_region}
"""the role commands (``hfgat <name>``); each raises ConfigError for bad input"""
