"""``hfgat bench``: the benchmarks' command lines (each writes JSON and PNG results), and
the checks of their options before anything starts."""

from __future__ import annotations

import math

from agents.features import EXPERIENCE, POS_WEIGHT

from .errors import ConfigError
from .options import check_checkpoint, check_int, check_out_dir, finite_float


def add_bench_parser(sub, parser_class) -> None:
    """The ``bench`` command and its subcommands, on the ``hfgat`` parser's subparsers."""
    b = sub.add_parser("bench", help="benchmarks that write JSON (and PNG) results")
    bs = b.add_subparsers(dest="bench", required=True, parser_class=parser_class)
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
    de = bs.add_parser("decision", help="CPU per decision with the numpy layers and with torch's, and whether both "
                                        "fly the same mission (in process)")
    de.add_argument("--cells", default="swap:30,crossing:30", help="scenario:uavs pairs (comma-separated)")
    de.add_argument("--seed", type=int, default=901, help="mission seed")
    de.add_argument("--out", default="bench/results", help="folder for decision.json and decision.png")
    po = bs.add_parser("policy", help="issue 21's cells: HF-GAT (shield off and on) vs geometric and ORCA, "
                                      "multi-process lockstep runs, mean and se over unseen seeds")
    po.add_argument("--cells", default="swap:30,crossing:30", help="scenario:uavs pairs (comma-separated)")
    po.add_argument("--stacks", default="hfgat,hfgat+shield,geometric,orca",
                    help="hfgat, hfgat+shield, geometric, orca, hfgat+fl (federated learning, clean, adaptive "
                         "privacy), hfgat+fl+dp=static:EPS|off (clean, another privacy) or hfgat+fl+ATTACK/AGG "
                         "(30 %% Byzantine, e.g. hfgat+fl+alie/fedavg), comma-separated")
    po.add_argument("--seeds", default="901,902,903,904,905", help="mission seeds (training never flew these)")
    po.add_argument("--out", default="bench/results", help="folder for policy.json, policy.png and the runs")
    po.add_argument("--summarize-only", action="store_true",
                    help="rebuild policy.json and policy.png from the runs already under --out (nothing flies)")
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
    ws.add_argument("--cells", default=None,
                    help="scenario:uavs pairs, each flown as long as bench policy flies it (default: swap:30 for "
                         "30 s and crossing:30 for 40 s)")
    ws.add_argument("--out", default="bench/results")
    fs = bs.add_parser("fear-sweep", help="the shipped model made uniformly more fearful (its federated part's "
                                          "bias raised), or moved to a trust region's ends (--radius), shield off: "
                                          "what the probe reads and how it flies (in process)")
    fs.add_argument("--shifts", default=None, help="bias shifts of the danger logit (comma-separated; default 0,1,2)")
    fs.add_argument("--seeds", default="901,902,903", help="mission seeds")
    fs.add_argument("--cells", default="crossing:30", help="scenario:uavs pairs (comma-separated)")
    fs.add_argument("--danger-gate-m", type=float, default=None,
                    help="an experiment: count a pair's danger only below this predicted closest approach, m "
                         "(writes fear-sweep-gate-Xm.json)")
    fs.add_argument("--radius", type=float, default=None,
                    help="instead of --shifts, fly the shipped part and the ends of a trust region of this radius: "
                         "the most fearful and most fearless within it on average over the probe's held-out pairs "
                         "(writes fear-sweep[-gate-Xm]-trust-R.json)")
    fs.add_argument("--out", default="bench/results", help="folder for the sweep's JSON and PNG")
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


def cmd_bench(a) -> int:
    """Run the benchmark ``a.bench`` with the options of ``a`` (after checking them)."""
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
        policy(a.out, cells, stacks, _int_list(a.seeds, "--seeds"), summarize_only=a.summarize_only)
        return 0
    if a.bench == "decision":
        from .bench.decision import decision
        from .bench.policy import parse_args

        check_int(a.seed, "--seed", 0, 2**63 - 1, "a seed")
        cells, _ = parse_args(a.cells, "hfgat", lambda scen, n: _bench_runs(scen, n, None))
        decision(a.out, cells, a.seed)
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
        from .bench.weight import SCENARIOS, weight_sweep

        scenarios = SCENARIOS
        if a.cells is not None:
            from .bench.policy import parse_args

            cells, _ = parse_args(a.cells, "hfgat", lambda scen, n: _bench_runs(scen, n, None))
            scenarios = tuple((scen, n, None) for scen, n in cells)
        weight_sweep(a.out, weights, seeds, scenarios)
        return 0
    if a.bench == "fear-sweep":
        shifts = _float_list("0,1,2" if a.shifts is None else a.shifts, "--shifts")
        if not all(-10 <= d <= 10 for d in shifts):
            raise ConfigError(f"--shifts: expected bias shifts in [-10, 10] (got {a.shifts!r})")
        seeds = _int_list(a.seeds, "--seeds")
        gate = a.danger_gate_m
        if gate is not None and not (math.isfinite(gate) and 0 < gate <= 100):
            raise ConfigError(f"--danger-gate-m: expected a distance in (0, 100] m (got {gate!r})")
        if a.radius is not None and not (math.isfinite(a.radius) and 0 < a.radius <= 100):
            raise ConfigError(f"--radius: expected a trust radius in (0, 100] (got {a.radius!r})")
        if a.radius is not None and a.shifts is not None:
            raise ConfigError("--radius: flies the trust region's ends instead of --shifts; give one of them")
        from .bench.policy import parse_args

        cells, _ = parse_args(a.cells, "hfgat", lambda scen, n: _bench_runs(scen, n, None))
        from .bench.fear import fear_sweep

        fear_sweep(a.out, shifts, seeds, cells, gate, a.radius)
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
