"""The ``hfgat`` command: run, scenarios, bench."""

from __future__ import annotations

import argparse
import math
import sys

from agents.features import EXPERIENCE, POS_WEIGHT
from agents.privacy import POSITION_EPSILON
from fedmath.aggregate import AGGREGATIONS, SERVER_LR

from . import roles
from .errors import ConfigError, RunError
from .options import check_checkpoint, check_int, check_out_dir, finite_float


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
    b = sub.add_parser("bench", help="benchmarks that write JSON (and PNG) results")
    bs = b.add_subparsers(dest="bench", required=True, parser_class=_Parser)
    sc = bs.add_parser("scale", help="10..500 UAV processes in lockstep")
    sc.add_argument("--sizes", default="10,50,100,200,500", help="comma-separated UAV counts")
    sc.add_argument("--duration", type=finite_float, default=10.0, help="simulated seconds per run")
    sc.add_argument("--scenario", default="urban")
    sc.add_argument("--out", default="bench/results", help="directory of scale.json and scale.png")
    sc.add_argument("--stack", default="hfgat", choices=["hfgat", "geometric", "monolithic", "orca"],
                    help="decision stack of the UAVs (default hfgat, with federated learning)")
    rt = bs.add_parser("realtime", help="end-to-end latency and CPU per role against swarm size, realtime clock")
    rt.add_argument("--sizes", default="10,20,30,40,50,100", help="comma-separated UAV counts")
    rt.add_argument("--stacks", default="geometric,hfgat", help="comma-separated decision stacks")
    rt.add_argument("--duration", type=finite_float, default=10.0, help="simulated (= wall) seconds per run")
    rt.add_argument("--scenario", default="urban")
    rt.add_argument("--out", default="bench/results", help="directory of realtime.json and realtime.png")
    la = bs.add_parser("layers", help="agent compute per decision, layer 1 and layers 1+2, one process")
    la.add_argument("--uavs", type=int, default=100)
    la.add_argument("--ticks", type=int, default=200)
    la.add_argument("--checkpoint", default="")
    la.add_argument("--out", default="bench/results")
    po = bs.add_parser("policy", help="issue 21's cells: HF-GAT (shield off and on) vs geometric and ORCA, "
                                      "multi-process lockstep runs, mean and se over unseen seeds")
    po.add_argument("--cells", default="swap:30,crossing:30", help="scenario:uavs pairs (comma-separated)")
    po.add_argument("--stacks", default="hfgat,hfgat+shield,geometric,orca",
                    help="hfgat, hfgat+shield, geometric, orca, hfgat+fl (federated learning, clean, adaptive "
                         "privacy), hfgat+fl+dp=static:EPS|off (clean, another privacy) or hfgat+fl+ATTACK/AGG "
                         "(30 %% Byzantine, e.g. hfgat+fl+alie/fedavg), comma-separated")
    po.add_argument("--seeds", default="901,902,903,904,905", help="mission seeds (training never flew these)")
    po.add_argument("--out", default="bench/results", help="folder for policy.json, policy.png and the runs")
    pr = bs.add_parser("probe", help="what federated learning left in the danger network: each federated run "
                                     "of a bench policy folder, on a head-on and a harmless encounter")
    pr.add_argument("--out", default="bench/results", help="a bench policy folder (with policy-runs/); writes probe.json")
    ow = bs.add_parser("orca-sweep", help="a fair ORCA: radius margin x time horizon on training seeds (in process)")
    ow.add_argument("--margins", default="0.25,0.5,1.0,1.5", help="radius margins, m (comma-separated)")
    ow.add_argument("--horizons", default="3,5,8", help="time horizons, s (comma-separated)")
    ow.add_argument("--seeds", default="1,2", help="training seeds")
    ow.add_argument("--out", default="bench/results")
    ws = bs.add_parser("weight-sweep", help="the learned cost's danger weight on tuning seeds (in process)")
    ws.add_argument("--weights", default="8,4,2", help="danger weights (comma-separated)")
    ws.add_argument("--seeds", default="3,4", help="tuning seeds (neither training's nor bench policy's)")
    ws.add_argument("--out", default="bench/results")
    av = bs.add_parser("avoidance", help="collision/success: urban (clean, faults) and planar vs ORCA")
    av.add_argument("--uavs", type=int, default=100, help="UAVs of the urban runs")
    av.add_argument("--planar-uavs", type=int, default=30)
    av.add_argument("--seeds", default="1,2")
    av.add_argument("--urban-duration", type=finite_float, default=120.0)
    av.add_argument("--out", default="bench/results")
    lg = bs.add_parser("ledger", help="consensus latency (clean, crashed, forking, 10 %% loss), DHT of 64 nodes, "
                                      "audit overhead vs blockchain logging, ZK proof timing")
    lg.add_argument("--peers", type=int, default=7)
    lg.add_argument("--transactions", type=int, default=200, help="decisions per consensus condition")
    lg.add_argument("--dht-nodes", type=int, default=64)
    lg.add_argument("--audit-events", type=int, default=200,
                    help="critical events per audit-overhead run (default 200: the per-event CPU is a "
                         "difference against an idle network, and more events make it steadier)")
    lg.add_argument("--audit-repeats", type=int, default=3,
                    help="audit-overhead comparisons on fresh networks; targets on their means (default 3)")
    lg.add_argument("--gossip-sweep", action="store_true",
                    help="also the clean condition at other relay stall timers and push-gossip periods")
    lg.add_argument("--out", default="bench/results")
    lc = bs.add_parser("consensus", help="the clean consensus condition repeated, beside the machine's speed")
    lc.add_argument("--peers", type=int, default=7)
    lc.add_argument("--repeats", type=int, default=10)
    lc.add_argument("--transactions", type=int, default=200, help="decisions per run")
    lc.add_argument("--gap", type=finite_float, default=10.0, help="seconds between runs")
    lc.add_argument("--cpus", default="",
                    help="comma-separated CPU counts (e.g. 1,2): each repeat runs once pinned to each, interleaved")
    lc.add_argument("--name", default="ledger-consensus-repeats", help="results file name (NAME.json, NAME.png)")
    lc.add_argument("--out", default="bench/results")
    la = bs.add_parser("ledger-audit", help="audit overhead vs blockchain logging at several numbers of ledger peers")
    la.add_argument("--peers", default="4,7,10", help="comma-separated peer counts, each 4-10")
    la.add_argument("--events", type=int, default=200, help="critical events per run")
    la.add_argument("--repeats", type=int, default=2, help="fresh networks per peer count")
    la.add_argument("--sth-intervals", default="",
                    help="comma-separated tree-head intervals in seconds (e.g. 0.5,1,2,5): instead of the peer "
                         "counts, the audit path at each interval (one --peers count), beside its record delay")
    la.add_argument("--name", default=None,
                    help="results file name (NAME.json, NAME.png; default ledger-audit-peers, with "
                         "--sth-intervals ledger-audit-sth)")
    la.add_argument("--out", default="bench/results")
    bo = bs.add_parser("boards", help="per-role processes across network namespaces (boards) with bandwidth "
                                      "limits and loss on one board: each board's traffic (root)")
    bo.add_argument("--boards", type=int, default=3)
    bo.add_argument("--uavs-per-board", type=int, default=2)
    bo.add_argument("--kbit", type=int, default=2000, help="each board's link, kbit/s each way (tbf)")
    bo.add_argument("--loss", type=finite_float, default=5.0, help="percent of packets the last board loses")
    bo.add_argument("--duration", type=finite_float, default=20.0)
    bo.add_argument("--out", default="bench/results")
    se = bs.add_parser("security", help="what mutual TLS and access control cost per message and per decision")
    se.add_argument("--repeats", type=int, default=2)
    se.add_argument("--uavs", type=int, default=10)
    se.add_argument("--duration", type=finite_float, default=20.0)
    se.add_argument("--out", default="bench/results")
    ag = bs.add_parser("aggregate", help="trimmed mean of 50 x 100 000: compiled kernel vs numpy sort")
    ag.add_argument("--reps", type=int, default=50)
    ag.add_argument("--out", default="bench/results")
    pv = bs.add_parser("privacy", help="privacy-utility study: learning under DP over many seeds (in process, "
                                       "real Algorithm 1 and DP release, held-out world labels)")
    pv.add_argument("--seeds", type=int, default=8)
    pv.add_argument("--etas", default="0.02,0.2", help="server learning rates (eta of Algorithm 1)")
    pv.add_argument("--releases", type=int, default=20, help="updates each UAV releases (a 40 s mission at 2 s)")
    pv.add_argument("--name", default="privacy", help="results file name (NAME.json, NAME.png)")
    pv.add_argument("--objective", default="bce",
                    help="bce (plain), balanced (positives weighted (1-p)/p, the missions' default) or "
                         "balanced-at-0.8 (4(1-p)/p)")
    pv.add_argument("--out", default="bench/results")
    fe = bs.add_parser("federated", help="attacks x aggregation, static vs adaptive DP, trimmed-mean speed")
    fe.add_argument("--uavs", type=int, default=50)
    fe.add_argument("--byzantine", type=int, default=15)
    fe.add_argument("--duration", type=finite_float, default=40.0)
    fe.add_argument("--scenario", default="crossing", help="default: crossing (flows that last the mission)")
    fe.add_argument("--attacks", default="signflip,scale,gaussian,labelflip,alie,ipm")
    fe.add_argument("--name", default="federated-crossing", help="results file name (NAME.json)")
    fe.add_argument("--server-lr", type=finite_float, default=0.2, help="eta of Algorithm 1")
    fe.add_argument("--fl-pos-weight", type=finite_float, default=POS_WEIGHT, help="the runs' --fl-pos-weight (1: plain BCE)")
    fe.add_argument("--fl-experience", type=int, default=EXPERIENCE, help="the runs' --fl-experience (0: the last 32 windows)")
    fe.add_argument("--privacy-seeds", default="1,2,3,4,5", help="missions of adaptive vs static epsilon")
    fe.add_argument("--attack-seeds", default="1,2,3,4,5", help="missions of each attack with the trimmed mean")
    fe.add_argument("--resume", action="store_true", help="run only the missions without results under NAME-runs/")
    fe.add_argument("--skip-extras", action="store_true", help="attacks only: no false-position or static-DP runs")
    fe.add_argument("--summarize-only", action="store_true",
                    help="rebuild NAME.json from the runs under NAME-runs/ without running (after a metric change)")
    fe.add_argument("--out", default="bench/results")
    return ap


def _cmd_run(a) -> int:
    from .launcher import Launcher, RunOptions
    from .results import summary_lines

    opts = RunOptions(a.scenario, a.uavs, a.duration, a.seed, a.clock, not a.no_avoid, a.out, a.routers, a.quiet,
                      not a.no_figures, stack=a.stack, privacy_epsilon=a.privacy_epsilon, checkpoint=a.checkpoint,
                      fl=not a.no_fl, byzantine=a.byzantine, attack=a.attack, aggregation=a.aggregation, dp=a.dp,
                      privacy_budget=a.privacy_budget, ledger_peers=a.ledger_peers,
                      ledger_forkers=a.ledger_forkers, ledger_sth_interval=a.ledger_sth_interval,
                      server_lr=a.server_lr, secure=a.secure, shield=a.shield == "on",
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


def _int_list(text: str, opt: str, lo: int = 0, hi: int = 2**63 - 1) -> tuple[int, ...]:
    """A comma-separated list of integers in [lo, hi], or a ConfigError naming ``opt``."""
    parts = [x.strip() for x in text.split(",") if x.strip()]
    try:
        got = tuple(int(x) for x in parts if x.isdecimal())
    except ValueError:          # more than 4300 digits
        got = ()
    if not parts or len(got) != len(parts) or not all(lo <= x <= hi for x in got):
        raise ConfigError(f"{opt}: expected comma-separated integers from {lo} to {hi} (got {text[:80]!r})")
    return got


def _float_list(text: str, opt: str) -> tuple[float, ...]:
    """A comma-separated list of finite numbers, or a ConfigError naming ``opt``."""
    try:
        got = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        got = ()
    if not got or not all(math.isfinite(x) for x in got):
        raise ConfigError(f"{opt}: expected comma-separated numbers, each finite (got {text[:80]!r})")
    return got


def _bench_runs(scenario: str, uavs: int, duration: float | None) -> None:
    """That a benchmark's missions are valid runs (scenario, swarm size, duration), before
    it makes its output folder and starts the first: ConfigError otherwise."""
    from sim_world import spec as world_spec

    world_spec.load(scenario, {"uavs": uavs, "duration": duration})


def _cmd_bench(a) -> int:
    from sim_world.spec import MAX_UAVS

    check_out_dir(a.out)
    if a.bench == "layers":
        from agents import DEFAULT_CHECKPOINT

        check_int(a.uavs, "--uavs", 1, MAX_UAVS)
        check_int(a.ticks, "--ticks", 1, 1_000_000)
        check_checkpoint(a.checkpoint or DEFAULT_CHECKPOINT)
        from .bench.swarm import layers

        layers(a.out, a.uavs, a.ticks, a.checkpoint)
        return 0
    if a.bench == "ledger":
        if (not 4 <= a.peers <= 10 or a.transactions < 1 or a.dht_nodes < 4 or a.audit_events < 1
                or a.audit_repeats < 1):
            raise ConfigError("bench ledger: expected 4 <= --peers <= 10, --transactions >= 1, --dht-nodes >= 4, "
                              "--audit-events >= 1, --audit-repeats >= 1")
        from .bench.ledger import ledger

        ledger(a.out, a.peers, a.transactions, dht_nodes=a.dht_nodes, audit_events=a.audit_events,
               gossip_sweep=a.gossip_sweep, audit_repeats=a.audit_repeats)
        return 0
    if a.bench == "consensus":
        if not 4 <= a.peers <= 10 or a.repeats < 1 or a.transactions < 1 or not 0 <= a.gap <= 3600:
            raise ConfigError("bench consensus: expected 4 <= --peers <= 10, --repeats >= 1, --transactions >= 1, "
                              "0 <= --gap <= 3600 s")
        from .bench.harness import usable_cpus

        cpus = _int_list(a.cpus, "--cpus") if a.cpus.strip() else None
        have = usable_cpus()
        if cpus is not None and not all(1 <= c <= have for c in cpus):
            raise ConfigError(f"bench consensus: expected --cpus each 1-{have} (the CPUs this process may use), "
                              f"got {a.cpus!r}")
        from .bench.consensus import ledger_consensus_repeats

        ledger_consensus_repeats(a.out, a.peers, a.repeats, a.transactions, a.gap, a.name, cores=cpus)
        return 0
    if a.bench == "ledger-audit":
        counts = _int_list(a.peers, "--peers")
        if not all(4 <= n <= 10 for n in counts) or a.events < 1 or a.repeats < 1:
            raise ConfigError(f"bench ledger-audit: expected --peers each 4-10 (got {a.peers!r}), --events >= 1, "
                              "--repeats >= 1")
        if a.sth_intervals.strip():
            intervals = _float_list(a.sth_intervals, "--sth-intervals")
            if len(counts) != 1 or not all(0 < x <= 3600 for x in intervals):
                raise ConfigError(f"bench ledger-audit: with --sth-intervals, expected one --peers count (got "
                                  f"{a.peers!r}) and intervals each more than 0 and at most 3600 s")
            from .bench.audit import ledger_audit_sth_sweep

            ledger_audit_sth_sweep(a.out, intervals, counts[0], a.events, a.repeats, a.name or "ledger-audit-sth")
            return 0
        from .bench.audit import ledger_audit_sweep

        ledger_audit_sweep(a.out, counts, a.events, a.repeats, a.name or "ledger-audit-peers")
        return 0
    if a.bench == "boards":
        check_int(a.boards, "--boards", 3, 20, "boards")
        check_int(a.uavs_per_board, "--uavs-per-board", 1, 50, "UAVs")
        check_int(a.kbit, "--kbit", 64, 10_000_000, "kbit/s")
        if not (0 <= a.loss <= 50 and 1 <= a.duration <= 3600):
            raise ConfigError(f"bench boards: expected --loss 0-50 and --duration 1-3600 (got {a.loss}, {a.duration})")
        from pathlib import Path

        from .bench.boards import run_boards

        run_boards(Path(a.out), a.boards, a.uavs_per_board, a.kbit, a.loss, a.duration)
        return 0
    if a.bench == "security":
        check_int(a.repeats, "--repeats", 1, 20, "repeats")
        check_int(a.uavs, "--uavs", 2, 200, "UAVs")
        if not 1 <= a.duration <= 3600:
            raise ConfigError(f"bench security: expected --duration 1-3600 (got {a.duration})")
        from .bench.security import security

        security(a.out, repeats=a.repeats, uavs=a.uavs, duration=a.duration)
        return 0
    if a.bench == "aggregate":
        if a.reps < 1:
            raise ConfigError(f"bench aggregate: expected --reps >= 1 (got {a.reps})")
        from .bench.federated import aggregation_speed

        aggregation_speed(reps=a.reps, out_dir=a.out)
        return 0
    if a.bench == "privacy":
        from .bench.privacy import OBJECTIVES, privacy

        etas = _float_list(a.etas, "--etas")
        if not all(0 < e <= 10 for e in etas):
            raise ConfigError(f"--etas: expected comma-separated learning rates in (0, 10] (got {a.etas!r})")
        if a.seeds < 1 or a.releases < 1:
            raise ConfigError(f"bench privacy: expected --seeds >= 1 and --releases >= 1 (got {a.seeds}, {a.releases})")
        if a.objective not in OBJECTIVES:
            raise ConfigError(f"--objective: expected one of {', '.join(OBJECTIVES)} (got {a.objective!r})")
        privacy(a.out, a.seeds, etas, releases=a.releases, name=a.name, objective=a.objective)
        return 0
    if a.bench == "federated":
        from agents.attacks import GRADIENT_ATTACKS

        chosen = tuple(x for x in a.attacks.split(",") if x)
        bad = [x for x in chosen if x not in GRADIENT_ATTACKS]
        if bad:
            raise ConfigError(f"--attacks: unknown {bad[0]!r}; accepted: {', '.join(GRADIENT_ATTACKS)}")
        if not 0 < a.server_lr <= 10:
            raise ConfigError(f"--server-lr: expected in (0, 10] (got {a.server_lr})")
        if not 0 < a.fl_pos_weight <= 1e4:
            raise ConfigError(f"--fl-pos-weight: expected a weight in (0, 10000] (got {a.fl_pos_weight})")
        if a.fl_experience != 0 and not 32 <= a.fl_experience <= 4096:
            raise ConfigError(f"--fl-experience: expected 0 (the last 32 windows) or 32 to 4096 (got {a.fl_experience})")
        _bench_runs(a.scenario, a.uavs, a.duration)
        if not 0 <= a.byzantine < a.uavs:
            raise ConfigError(f"--byzantine: expected 0 <= F < {a.uavs} UAVs (got {a.byzantine})")
        seeds = {opt: _int_list(getattr(a, opt), "--" + opt.replace("_", "-"))
                 for opt in ("privacy_seeds", "attack_seeds")}
        from .bench.federated import federated

        federated(a.out, a.uavs, a.byzantine, a.duration, attacks_=chosen, scenario=a.scenario, name=a.name,
                  server_lr=a.server_lr, extras=not a.skip_extras, summarize_only=a.summarize_only,
                  privacy_seeds=seeds["privacy_seeds"], attack_seeds=seeds["attack_seeds"], resume=a.resume,
                  fl_pos_weight=a.fl_pos_weight, fl_experience=a.fl_experience)
        return 0
    if a.bench == "policy":
        from .bench.policy import parse_args, policy

        cells, stacks = parse_args(a.cells, a.stacks, lambda scen, n: _bench_runs(scen, n, None))
        policy(a.out, cells, stacks, _int_list(a.seeds, "--seeds"))
        return 0
    if a.bench == "probe":
        from pathlib import Path

        from .bench.probe import probe_runs

        if not (Path(a.out) / "policy-runs").is_dir():
            raise ConfigError(f"--out: expected a hfgat bench policy folder holding policy-runs/ (got {a.out!r})")
        if probe_runs(a.out) is None:
            raise ConfigError(f"--out: no federated run under {a.out}/policy-runs (bench policy stacks hfgat+fl...)")
        return 0
    if a.bench == "orca-sweep":
        margins, horizons = _float_list(a.margins, "--margins"), _float_list(a.horizons, "--horizons")
        if not all(0 <= m <= 10 for m in margins) or not all(0 < h <= 30 for h in horizons):
            raise ConfigError(f"--margins/--horizons: expected margins in [0, 10] m and horizons in (0, 30] s "
                              f"(got {a.margins!r}, {a.horizons!r})")
        seeds = _int_list(a.seeds, "--seeds")
        from .bench.orca import orca_sweep

        orca_sweep(a.out, margins, horizons, seeds)
        return 0
    if a.bench == "weight-sweep":
        weights = _float_list(a.weights, "--weights")
        if not all(0 < w <= 100 for w in weights):
            raise ConfigError(f"--weights: expected danger weights in (0, 100] (got {a.weights!r})")
        seeds = _int_list(a.seeds, "--seeds")
        from .bench.weight import weight_sweep

        weight_sweep(a.out, weights, seeds)
        return 0
    if a.bench == "avoidance":
        seeds = _int_list(a.seeds, "--seeds")
        _bench_runs("urban", a.uavs, a.urban_duration)
        check_int(a.planar_uavs, "--planar-uavs", 1, MAX_UAVS)
        from .bench.avoidance import avoidance

        avoidance(a.out, a.uavs, seeds, a.planar_uavs, a.urban_duration)
        return 0

    sizes = list(_int_list(a.sizes, "--sizes", 1, MAX_UAVS))
    _bench_runs(a.scenario, max(sizes), a.duration)
    from .bench.swarm import realtime, scale

    if a.bench == "realtime":
        stacks = [x for x in a.stacks.split(",") if x]
        bad = [x for x in stacks if x not in ("hfgat", "geometric", "monolithic", "orca")]
        if bad or not stacks:
            raise ConfigError(f"--stacks: unknown {bad[0] if bad else a.stacks!r}; accepted: hfgat, geometric, monolithic, orca")
        realtime(sizes, a.duration, a.scenario, stacks, a.out)
        return 0
    scale(sizes, a.duration, a.scenario, a.out, a.stack)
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
                "bench": _cmd_bench, **roles.COMMANDS}[args.cmd](args)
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
