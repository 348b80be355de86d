"""The ``hfgat`` command: run, scenarios, bench."""

from __future__ import annotations

import argparse
import sys

from agents.features import EXPERIENCE, POS_WEIGHT
from agents.privacy import POSITION_EPSILON
from fedmath.aggregate import AGGREGATIONS, SERVER_LR, TRUST_RADIUS

from . import roles
from .errors import ConfigError, RunError
from .cli_bench import add_bench_parser, cmd_bench
from .options import check_int, check_out_dir, finite_float


class _Parser(argparse.ArgumentParser):
    """argparse that reports a bad command line on one line and exits 2."""

    def error(self, message: str):  # noqa: D401
        print(f"{self.prog}: error: {message} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(2)


def _run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", help="scenario name (hfgat scenarios) or a .toml file; default: swap")
    p.add_argument("--uavs", type=int, help="number of UAV processes")
    p.add_argument("--duration", type=finite_float, help="mission time limit, simulated seconds")
    p.add_argument("--seed", type=int, help="root seed")
    p.add_argument("--clock", default="lockstep", choices=["realtime", "lockstep"], help="default: lockstep")
    p.add_argument("--no-avoid", action="store_true", help="goal seeking only (comparison mode)")
    p.add_argument("--out", help="results directory (default: runs/<time>-<scenario>-<run>)")
    p.add_argument("--routers", type=int, default=0, help="Zenoh routers (default: one per 250 UAVs)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--no-figures", action="store_true", help="do not write PNG figures")
    p.add_argument("--stack", default="hfgat", choices=["hfgat", "geometric", "monolithic", "orca"],
                   help="hfgat: Algorithm 2 with the learned layers (default); geometric: the avoidance controller "
                        "alone; monolithic: dense attention over every UAV heard; orca: RVO2 (exact in planar scenarios, "
                        "per-altitude slices in 3-D ones)")
    p.add_argument("--privacy-epsilon", type=finite_float, default=POSITION_EPSILON,
                   help=f"Laplace position privacy of broadcasts, per metre (default {POSITION_EPSILON:g}; 0 turns it off)")
    p.add_argument("--checkpoint", default="", help="model checkpoint (default: the shipped one)")
    p.add_argument("--no-fl", action="store_true", help="no regional servers / federated learning")
    p.add_argument("--byzantine", type=int, default=0, help="number of Byzantine UAVs")
    p.add_argument("--attack", default="", help="signflip, scale, gaussian, labelflip, alie, ipm, false-position")
    p.add_argument("--aggregation", default=AGGREGATIONS[0], choices=AGGREGATIONS)
    p.add_argument("--server-lr", type=finite_float, default=SERVER_LR, help=f"eta of Algorithm 1 (default {SERVER_LR:g})")
    p.add_argument("--trust-radius", type=finite_float, default=None,
                   help=f"keep each region's federated part within this L2 distance of the starting one "
                        f"(default {TRUST_RADIUS:g} with trimmed-mean, none with fedavg; 0: none)")
    p.add_argument("--dp", default="adaptive", help="adaptive (eq. 5), static:<epsilon> or off")
    p.add_argument("--privacy-budget", type=finite_float, default=0.0, help="total epsilon per UAV (0: no limit)")
    p.add_argument("--fl-pos-weight", type=finite_float, default=POS_WEIGHT,
                   help=f"weight of the positives in the federated loss (default {POS_WEIGHT:g}: balanced for the "
                        "shipped head's 1.6 %% near misses; 1: plain BCE)")
    p.add_argument("--fl-experience", type=int, default=EXPERIENCE,
                   help=f"local steps on 32 windows drawn from a reservoir of N (32-4096, default {EXPERIENCE}) "
                        "sampled over the whole mission; 0: on the last 32")
    p.add_argument("--ledger-peers", type=int, default=0, help="ledger peer processes (4-10; 0: none)")
    p.add_argument("--shield", default="on", choices=["on", "off"],
                   help="the safety shield: override only a command that would come within 2 m of another UAV or "
                        "1 m of an obstacle within 1 s; the interventions are counted (default on; the benchmarks "
                        "fly the paper's experiments with it off)")
    p.add_argument("--secure", action="store_true",
                   help="enrol every process (OUT/identity): mutual TLS on every link, access control at the "
                        "routers (each process may send only in its own name), enrolled signing keys")
    p.add_argument("--ledger-forkers", type=int, default=0,
                   help="of them, this many Byzantine: each signs a second event on the same self-parent every "
                        "fifth event and gives it to one peer (fewer than a third of the peers)")
    p.add_argument("--ledger-sth-interval", type=finite_float, default=None,
                   help="seconds between a ledger log's co-signed tree heads (default 1): how long a critical "
                        "event waits at most for its audit record; longer shares each round among more events")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="hfgat", description="HF-GAT UAV swarm: multi-process runs over Zenoh")
    sub = ap.add_subparsers(dest="cmd", required=True, parser_class=_Parser)
    _run_args(sub.add_parser("run", help="run a swarm mission"))
    sub.add_parser("scenarios", help="list the scenarios")
    t = sub.add_parser("train", help="generate data, train layers 1 and 2, write a checkpoint")
    t.add_argument("--budget", default="default", help="default or tiny")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--out", default="runs/train", help="directory of metrics and the learning curve")
    t.add_argument("--checkpoint", default="", help="where to write the checkpoint (default: OUT/hfgat.pt)")
    roles.add_parsers(sub)
    au = sub.add_parser("audit", help="audit records of critical events")
    aus = au.add_subparsers(dest="audit", required=True, parser_class=_Parser)
    av_ = aus.add_parser("verify", help="check a record offline: signature, proof, inclusion, co-signed tree head")
    av_.add_argument("record", nargs="?", help="an audit record (JSON file)")
    av_.add_argument("--key", help="instead of a file: the record's DHT key or hash(proof), hex (a unique prefix "
                                   "of at least 8 digits), looked up in --run")
    av_.add_argument("--run", help="a run directory (hfgat run --out) holding ledger/audit and ledger/peers.json")
    av_.add_argument("--peers", help="JSON list of the ledger peers' public keys (hex); default: the run's "
                                     "ledger/peers.json")
    av_.add_argument("--uavs", help="JSON list of the UAVs' public keys (hex, by UAV id); default: the run's "
                                    "ledger/uavs.json if there is one (else the record's own key is not checked)")
    al_ = aus.add_parser("list", help="list a run's audit records (and verify each)")
    al_.add_argument("run", help="a run directory (hfgat run --out)")
    al_.add_argument("--peers", help="JSON list of the ledger peers' public keys (hex); default: the run's")
    al_.add_argument("--uavs", help="JSON list of the UAVs' public keys (hex, by UAV id); default: the run's")
    add_bench_parser(sub, _Parser)
    return ap


def _cmd_run(a) -> int:
    from .launcher import Launcher, RunOptions
    from .results import summary_lines

    opts = RunOptions(a.scenario, a.uavs, a.duration, a.seed, a.clock, not a.no_avoid, a.out, a.routers, a.quiet,
                      not a.no_figures, stack=a.stack, privacy_epsilon=a.privacy_epsilon, checkpoint=a.checkpoint,
                      fl=not a.no_fl, byzantine=a.byzantine, attack=a.attack, aggregation=a.aggregation, dp=a.dp,
                      privacy_budget=a.privacy_budget, ledger_peers=a.ledger_peers,
                      ledger_forkers=a.ledger_forkers, ledger_sth_interval=a.ledger_sth_interval,
                      server_lr=a.server_lr, trust_radius=a.trust_radius, secure=a.secure, shield=a.shield == "on",
                      fl_pos_weight=a.fl_pos_weight, fl_experience=a.fl_experience)
    launcher = Launcher(opts)
    res = launcher.run()
    if res.get("end_reason") == "interrupted":
        return 130
    for line in summary_lines(res):
        print(line)
    print(f"results: {launcher.out / 'results.json'}")
    return 0


def _cmd_scenarios(a) -> int:  # noqa: ARG001
    from sim_world import scenarios

    for name in scenarios.NAMES:
        print(f"{name:10s} {scenarios.module(name).DESCRIPTION}  (defaults: {scenarios.default_toml(name).name})")
    return 0


def _cmd_train(a) -> int:
    from hfgat.training import train

    from pathlib import Path

    # the missions' seeds are 90 000 + seed + 1000 r + s, and must stay 64-bit
    check_int(a.seed, "--seed", 0, 2**62, "a seed")
    check_out_dir(a.out)
    if a.checkpoint:
        ck = Path(a.checkpoint)
        if ck.exists() and not ck.is_file():
            raise ConfigError(f"--checkpoint: {ck} exists and is not a file; expected the path of the file to write")
        if ck.parent != Path(a.out) and not ck.parent.is_dir():
            raise ConfigError(f"--checkpoint: {ck.parent} is not a directory; expected the checkpoint's path in an "
                              "existing directory (or in --out)")
        check_out_dir(ck.parent, "--checkpoint")
    train(a.out, a.budget, a.seed, a.checkpoint or None)
    return 0


def _audit_keys(given: str | None, name: str, a, near) -> list[bytes] | None:
    """Public keys from ``given`` (a file named on the command line: it must exist), else
    from the run's ledger/NAME or the one beside the record's audit directory; None if
    there is none."""
    from pathlib import Path

    from .identity import key_list_file, public_keys

    cands = [Path(given)] if given else []
    if not given:
        if getattr(a, "run", None):
            cands.append(Path(a.run) / "ledger" / name)
        if near is not None:
            cands.append(near.resolve().parent.parent / name)
    for c in cands:
        if c.is_file() or given:
            return public_keys(key_list_file(c, "audit"), f"audit: {c}")
    return None


def _audit_peers(a, near):
    keys = _audit_keys(a.peers, "peers.json", a, near)
    if keys is None:
        raise ConfigError("audit: no peer keys: give --peers FILE or --run DIR (with ledger/peers.json)")
    return keys


def _audit_records(run: str) -> list:
    from pathlib import Path

    d = Path(run) / "ledger" / "audit"
    if not d.is_dir():
        raise ConfigError(f"audit: {d} does not exist (a run with --ledger-peers writes it)")
    return sorted(d.glob("*.json"))


def _cmd_audit(a) -> int:
    from pathlib import Path

    from ledger.audit import AuditRecord, verify

    def load(path: Path) -> AuditRecord:
        accepted = "expected an audit record (a JSON file, as a run writes under ledger/audit)"
        try:
            if not path.is_file() or path.stat().st_size > 16 << 20:
                raise ValueError("not a regular file of at most 16 MiB")
            return AuditRecord.from_json(path.read_text())
        except (OSError, ValueError) as exc:
            raise ConfigError(f"audit: {path}: {' '.join(str(exc).split())[:160]}; {accepted}") from None

    if a.audit == "list":
        files = _audit_records(a.run)
        keys = _audit_peers(a, None)
        uavs = _audit_keys(a.uavs, "uavs.json", a, None)
        bad = 0
        print(f"{len(files)} audit record(s) in {Path(a.run) / 'ledger' / 'audit'}")
        for f in files:
            rec = load(f)
            problems = verify(rec, keys, uavs)
            bad += bool(problems)
            print(f"{f.stem[:16]}  uav {rec.uav:4d}  {rec.event:34s} leaf {rec.leaf_index:4d}/{rec.tree_size:<4d} "
                  f"co-signed {len(rec.cosignatures)}/{len(keys)}  {'REJECTED: ' + '; '.join(problems) if problems else 'OK'}")
        return 1 if bad else 0
    if bool(a.record) == bool(a.key):
        raise ConfigError("audit verify: give a RECORD file or --key K (with --run DIR), not both")
    if a.key:
        k = a.key.lower()
        if len(k) < 8 or any(ch not in "0123456789abcdef" for ch in k) or not a.run:
            raise ConfigError("audit verify --key: expected at least 8 hex digits, and --run DIR")
        hits = [f for f in _audit_records(a.run) if f.stem.startswith(k) or load(f).key.hex().startswith(k)]
        if len(hits) != 1:
            raise ConfigError(f"audit verify --key {a.key}: {len(hits)} records match (expected exactly 1)")
        path = hits[0]
    else:
        path = Path(a.record)
    rec = load(path)
    keys = _audit_peers(a, path)
    uavs = _audit_keys(a.uavs, "uavs.json", a, path)
    problems = verify(rec, keys, uavs)
    if problems:
        print(f"REJECTED {path}: " + "; ".join(problems))
        return 1
    print(f"OK {path}: UAV {rec.uav} ({'its registered key' if uavs is not None else 'its key NOT checked: no uavs.json'}), "
          f"event {rec.event!r}, leaf {rec.leaf_index} of {rec.tree_size}, "
          f"hash(proof) {rec.key.hex()[:16]}..., co-signed by {len(rec.cosignatures)} of {len(keys)} peers")
    return 0


def _interrupted(signum, frame):  # noqa: ARG001
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    import os
    import signal

    from .proc import PARENT_ENV, exit_interrupted

    os.environ.pop(PARENT_ENV, None)     # ours to give our own children, not to inherit
    args = build_parser().parse_args(argv)
    # run: Ctrl-C ends it at once until its launcher relays signals to what it started;
    # the other commands clean up on KeyboardInterrupt (their finally blocks)
    signal.signal(signal.SIGINT, exit_interrupted if args.cmd == "run" else signal.default_int_handler)
    if args.cmd not in ("run", *roles.COMMANDS):
        # a benchmark stopped with SIGTERM closes its networks as on Ctrl-C (its finally
        # blocks run); run and ledger-peer handle both signals themselves
        signal.signal(signal.SIGTERM, _interrupted)
    try:
        return {"run": _cmd_run, "scenarios": _cmd_scenarios, "train": _cmd_train, "audit": _cmd_audit,
                "bench": cmd_bench, **roles.COMMANDS}[args.cmd](args)
    except ConfigError as exc:
        print(f"hfgat: error: {exc}", file=sys.stderr)
        return 2
    except RunError as exc:
        print(f"hfgat: run failed: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("hfgat: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader (e.g. `| head`) went away: stop quietly, as other CLI tools do
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1


if __name__ == "__main__":
    sys.exit(main())
