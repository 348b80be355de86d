"""``hfgat run``: start routers, the world and the UAV processes, wait for readiness on
liveliness tokens, supervise, stop everything cleanly, write ``results.json``."""

from __future__ import annotations

import json
import math
import os
import secrets
import signal
import subprocess
import sys
import threading
import time
from functools import cached_property
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import results, wire
from .control import ControlKey
from .errors import RunError, WireError
from .guard import CallbackErrors
from .config import to_dict
from .keys import Keys
from .enroll import enroll
from .membership import LedgerMembership
from .pki import ledger_cn, load_identity, region_cn, router_cn, uav_cn
from .roles import agent_config, initial_head, server_config
from .run_options import RunOptions
from .regions import region_count
from .proc import SignalRelay, child_env, cpu_s, pss_mb, send_signal
from .progress import ProgressBar

UAVS_PER_ROUTER = 250




@dataclass
class Child:
    role: str
    ident: int
    proc: object
    died_reported: bool = False
    label: str = ""

    @property
    def pid(self) -> int:
        return self.proc.pid

    def exitcode(self):
        return self.proc.poll() if isinstance(self.proc, subprocess.Popen) else self.proc.exitcode


def _describe_exit(code) -> str:
    if code is None:
        return "running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


class Launcher:
    def __init__(self, opts: RunOptions) -> None:
        from sim_world import spec as world_spec

        opts.check()
        self.opts = opts
        over = {"uavs": opts.uavs, "duration": opts.duration, "seed": opts.seed, **(opts.overrides or {})}
        self.spec = world_spec.load(opts.scenario, over)
        if opts.stack == "monolithic":
            # the non-hierarchical baseline hears every UAV in range: O(n) per UAV, O(n^2) in all
            from dataclasses import replace

            self.spec = replace(self.spec, radio=replace(self.spec.radio, max_neighbours=max(self.spec.uavs, 1)))
        self.scenario = self.spec.build()
        opts.check_for(self.spec)
        self.fl = opts.fl and opts.stack == "hfgat" and opts.avoid
        rng = np.random.default_rng([self.spec.seed, 0xB42])
        self.byzantine = sorted(int(i) for i in rng.choice(self.spec.uavs, opts.byzantine, replace=False)) \
            if opts.byzantine else []
        self.run_id = secrets.token_hex(4)
        self.keys = Keys(self.run_id)
        stamp = time.strftime("%Y%m%d-%H%M%S")
        self.out = Path(opts.out or f"runs/{stamp}-{self.spec.scenario}-{self.run_id}")
        self.stop = threading.Event()
        self.children: list[Child] = []
        self.uav_children: dict[int, Child] = {}
        self.deaths: list[dict] = []
        """every process that died during the run: role, id, pid, how, when"""
        self.server_deaths: list[dict] = []
        self.failure: str | None = None
        """why the run had to end early (its router or world died)"""
        self.killed_at_stop: list[str] = []
        """processes that did not stop on SIGTERM within the grace period"""
        self.stop_s: dict[str, float] = {}
        """role -> the longest any of its processes took from SIGTERM to exit, s"""
        self.expected_tokens: set[tuple[str, str]] = set()
        self.control = ControlKey.generate(self.keys.base)
        """the run's control key: signs ctl/start; the world gets it to sign progress and done"""
        self.pss: dict[int, float] = {}
        self.other_pss: dict[str, float] = {}
        self.cpu: dict[str, float] = {}
        self.live: set[tuple[str, str]] = set()
        self.cond = threading.Condition()
        self.progress: wire.Progress | None = None
        self.done: wire.Done | None = None
        self.malformed = 0
        """control messages and liveliness tokens dropped here (bad, unsigned or unknown)"""
        self.errors = CallbackErrors("launcher")
        self.enrolled = None
        """the run's deployment when --secure (hfgat.pki.Deployment; its identities under OUT/identity)"""

    # ------------------------------------------------------------ messages
    def _on_alive(self, sample) -> None:
        import zenoh

        try:
            role, ident = self.keys.parse_alive(str(sample.key_expr))
        except WireError:
            role = ident = None
        with self.cond:
            if (role, ident) not in self.expected_tokens:
                self.malformed += 1    # a token no process of this run declares
                return
            if sample.kind == zenoh.SampleKind.DELETE:
                self.live.discard((role, ident))
            else:
                self.live.add((role, ident))
            self.cond.notify_all()

    def _on_ctl(self, sample) -> None:
        try:
            msg = wire.decode(sample.payload.to_bytes(), verify=self.control)
            if not isinstance(msg, (wire.Progress, wire.Done)):
                raise WireError(f"a {msg.KIND} message on a control key of the world")
        except WireError:
            with self.cond:
                self.malformed += 1
            return
        with self.cond:
            if isinstance(msg, wire.Progress):
                self.progress = msg
            elif isinstance(msg, wire.Done):
                self.done = msg
            self.cond.notify_all()

    # ------------------------------------------------------------ processes
    def _say(self, text: str) -> None:
        if not self.opts.quiet:
            print(text, file=sys.stderr, flush=True)

    def _popen(self, role: str, ident: int, args: list[str]) -> Child:
        log = open(self.out / "logs" / f"{role}-{ident}.log", "ab")
        env = child_env()
        root = str(Path(__file__).resolve().parent.parent)
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        p = subprocess.Popen([sys.executable, *args], stdout=log, stderr=subprocess.STDOUT, env=env,
                             stdin=subprocess.DEVNULL, start_new_session=True)
        log.close()
        c = Child(role, ident, p)
        self.children.append(c)
        return c

    def _start_routers(self) -> list[str]:
        from .zconf import free_port, tcp_endpoint, wait_port

        n = self._n_routers
        endpoints: list[str] = []
        for i in range(n):
            if self.stop.is_set():
                raise KeyboardInterrupt
            port = free_port()
            ep = tcp_endpoint("127.0.0.1", port, secure=self.enrolled is not None)
            args = ["-m", "hfgat.router", "--listen", ep, "--run", self.run_id, "--id", str(i)]
            if self.enrolled is not None:
                args += ["--identity", self._identity(router_cn(i))]
            if endpoints:
                args += ["--connect", endpoints[0]]
            self._popen("router", i, args)
            wait_port("127.0.0.1", port, 20.0)
            endpoints.append(ep)
        return endpoints

    def _wait_ready(self, expected: set[tuple[str, str]], timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        last = -1
        with self.cond:
            while not expected <= self.live:
                if self.stop.is_set():
                    raise KeyboardInterrupt
                self._check_children(startup=True)
                have = len(expected & self.live)
                if have != last and not self.opts.quiet and len(expected) > 1 and sys.stderr.isatty():
                    last = have
                    print(f"\r  {what}: {have}/{len(expected)} ready", end="", file=sys.stderr, flush=True)
                left = deadline - time.monotonic()
                if left <= 0:
                    missing = sorted(expected - self.live)[:5]
                    raise RunError(f"{what}: {len(expected - self.live)} not ready after {timeout:.0f} s (e.g. {missing})")
                self.cond.wait(min(left, 0.2))
        if not self.opts.quiet and len(expected) > 1 and sys.stderr.isatty():
            print(file=sys.stderr)

    def _check_children(self, startup: bool = False) -> None:
        """Record every child that died since the last look. A UAV, regional server or
        ledger peer that dies is reported and the run goes on; a router or the world
        ends it (``failure``)."""
        for c in self.children:
            code = c.exitcode()
            if code is None or c.died_reported:
                continue
            c.died_reported = True
            if c.role == "world" and code == 0 and self.done is not None:
                continue        # it ends by itself once it has sent its results
            how = _describe_exit(code)
            t = self.progress.t if self.progress else 0.0
            death = {"role": c.role, "id": c.label or c.ident, "pid": c.pid, "exit": how, "sim_t": t}
            if c.role == "uav":
                death["uav"] = c.ident
                self._say(f"\n! UAV {c.ident} (pid {c.pid}) died: {how}; the run goes on")
            elif c.role == "ledger":
                self._say(f"\n! ledger peer {c.ident} (pid {c.pid}) died: {how}; the others go on")
            elif c.role == "region":
                self.server_deaths.append({"server": c.label, "pid": c.pid, "exit": how})
                self._say(f"\n! regional server {c.label} (pid {c.pid}) died: {how}; its standby takes over")
            elif self.failure is None:
                self.failure = f"{c.role} {c.ident} (pid {c.pid}) exited unexpectedly: {how}"
                self._say(f"\n! {self.failure}: ending the run")
            self.deaths.append(death)
        if startup and self.failure:
            raise RunError(f"{self.failure}; see {self.out / 'logs'}")

    def _sample_pss(self) -> None:
        for uav, c in self.uav_children.items():
            if c.exitcode() is None:
                v = pss_mb(c.pid)
                if v is not None:
                    self.pss[uav] = max(self.pss.get(uav, 0.0), v)
        for c in self.children:
            if c.role != "uav" and c.exitcode() is None:
                v = pss_mb(c.pid)
                if v is not None:
                    key = f"{c.role}-{c.ident}"
                    self.other_pss[key] = max(self.other_pss.get(key, 0.0), v)

    def _cpu_by_role(self) -> dict[str, float]:
        """CPU seconds used so far by the live children, summed per role."""
        out: dict[str, float] = {}
        for c in self.children:
            v = cpu_s(c.pid) if c.exitcode() is None else None
            if v is not None:
                out[c.role] = out.get(c.role, 0.0) + v
        return out

    def _start_regional_servers(self, endpoints: list[str]) -> set[tuple[str, str]]:
        """An active and a standby server per region, each its own process."""
        theta0 = initial_head(self.opts.checkpoint)
        regions = self._regions
        tokens = set()
        for r in range(regions):
            for k in range(2):
                cfg = server_config(self.spec, self.opts, r, k, self.run_id, endpoints[:1], self._ledger, theta0,
                                    str(self.out / "regions"), self.control.public_hex, self._identity(region_cn(r, k)))
                path = self.out / f"region{r}.{k}.json"
                path.write_text(json.dumps(cfg))
                c = self._popen("region", r * 10 + k, ["-m", "regional_server", "--config", str(path)])
                c.label = f"{r}.{k}"
                tokens.add(("region", f"{r}.{k}"))
        return tokens

    def _identity(self, cn: str) -> str:
        """The identity directory of process ``cn`` ("" without --secure)."""
        return str(self.out / "identity" / cn) if self.enrolled is not None else ""

    @property
    def _n_routers(self) -> int:
        return self.opts.routers or max(1, math.ceil(self.spec.uavs / UAVS_PER_ROUTER))

    @property
    def _regions(self) -> int:
        return region_count(self.spec.uavs, self.spec.world.region_size)

    @cached_property
    def _ledger(self) -> LedgerMembership:
        """The run's ledger membership, as every process that takes part in it or acts on
        its decisions is configured: the peers' keys and, per region, the key its servers
        sign their decisions with, all derived from the run seed (none without peers)."""
        from .identity import peer_key, public_bytes, region_key

        n, seed = self.opts.ledger_peers, self.spec.seed
        if not n:
            return LedgerMembership()
        if self.enrolled is not None:
            return LedgerMembership(n, tuple(self.enrolled.peer_keys()), self.enrolled.authorities)
        return LedgerMembership(n, tuple(public_bytes(peer_key(seed, i)).hex() for i in range(n)),
                                tuple(public_bytes(region_key(seed, r)).hex() for r in range(self._regions)))

    def _start_ledger_peers(self, endpoints: list[str]) -> set[tuple[str, str]]:
        tokens = set()
        (self.out / "ledger").mkdir(parents=True, exist_ok=True)
        from .identity import public_bytes, uav_key

        (self.out / "ledger" / "peers.json").write_text(json.dumps(list(self._ledger.peer_keys)))
        # the UAVs' keys: a peer takes a critical event only if signed by its UAV's key,
        # and hfgat audit verify checks a record's key against them
        uavs = self.out / "ledger" / "uavs.json"
        uavs.write_text(json.dumps(self.enrolled.uav_keys() if self.enrolled is not None else
                                   [public_bytes(uav_key(self.spec.seed, u)).hex() for u in range(self.spec.uavs)]))
        for i in range(self.opts.ledger_peers):
            path = self.out / f"ledger{i}.json"
            path.write_text(json.dumps({"run": self.run_id, "connect": endpoints[:1], "index": i,
                                        "ledger": to_dict(self._ledger), "seed": self.spec.seed, "uav_keys": str(uavs),
                                        "behaviour": "fork" if i in self._forkers() else "honest",
                                        **({} if self.opts.ledger_sth_interval is None
                                           else {"sth_interval_s": self.opts.ledger_sth_interval}),
                                        "out": str(self.out / "ledger"), "identity": self._identity(ledger_cn(i)),
                                        **({"key_file": str(Path(self._identity(ledger_cn(i))) / "key.pem")}
                                           if self.enrolled is not None else {})}))
            self._popen("ledger", i, ["-m", "ledger", "--config", str(path)])
            tokens.add(("ledger", str(i)))
        return tokens

    def _forkers(self) -> set[int]:
        """The Byzantine (forking) ledger peers: the last ``ledger_forkers`` by index."""
        return set(range(self.opts.ledger_peers - self.opts.ledger_forkers, self.opts.ledger_peers))

    def _terminate_all(self) -> None:
        """SIGTERM everything (UAVs first, routers last), then SIGKILL what is left."""
        # one role at a time, the routers last, so every session closes while its router
        # still carries it; a process still there after 8 s dumps its stacks to its log
        order = [[c for c in self.children if c.role == role] for role in ("uav", "region", "ledger", "world", "router")]
        for group in order:
            signalled = [c for c in group if c.exitcode() is None]
            for c in signalled:
                send_signal(c.pid, signal.SIGTERM)
            t0 = time.monotonic()
            deadline = t0 + 8.0
            for c in group:
                while c.exitcode() is None and time.monotonic() < deadline:
                    time.sleep(0.02)
                if c.exitcode() is None:
                    send_signal(c.pid, signal.SIGUSR1)      # its stacks to its log (install_stop_handlers)
                    time.sleep(0.3)
                    send_signal(c.pid, signal.SIGKILL)
                    self.killed_at_stop.append(f"{c.role} {c.label or c.ident} (pid {c.pid})")
            if signalled:       # the last of them seen gone (the grace, if one had to be killed)
                self.stop_s[group[0].role] = round(min(time.monotonic(), deadline) - t0, 2)
            for c in group:
                if isinstance(c.proc, subprocess.Popen):
                    try:
                        c.proc.wait(timeout=5)
                    except subprocess.TimeoutExpired:
                        pass
                else:
                    c.proc.join(timeout=5)

    def _write_state(self, state: str, endpoints: list[str]) -> None:
        """``run.json``: run id, router endpoints and state, for tools that attach to a run."""
        (self.out / "run.json").write_text(json.dumps({"run": self.run_id, "routers": endpoints, "keys": self.keys.base,
                                                       "pid": os.getpid(), "state": state}))

    # ------------------------------------------------------------ the run
    def run(self) -> dict:
        import zenoh

        from agents import server

        from .zconf import client_config

        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "logs").mkdir(exist_ok=True)
        spec, sc, opts = self.spec, self.scenario, self.opts
        n = spec.uavs
        t_begin = time.monotonic()
        ctx = None
        session = None
        reason = "error"

        def _interrupt(signum):  # noqa: ARG001
            self.stop.set()
            with self.cond:
                self.cond.notify_all()

        signals = SignalRelay(_interrupt)
        self.expected_tokens = ({("world", "0")} | {("uav", str(i)) for i in range(n)}
                                | {("router", str(i)) for i in range(self._n_routers)}
                                | {("ledger", str(i)) for i in range(opts.ledger_peers)}
                                | ({("region", f"{r}.{k}") for r in range(self._regions) for k in range(2)} if self.fl else set()))
        try:
            self._say(f"hfgat run {self.run_id}: {spec.scenario}, {n} UAVs, {spec.duration:.0f} s, "
                      f"clock {opts.clock}, seed {spec.seed}, stack {opts.stack if opts.avoid else 'goal-seeking (no avoidance)'}")
            if opts.secure:
                self.enrolled = enroll(str(self.out / "identity"), self.run_id, n, self._regions, opts.ledger_peers,
                                       self._n_routers)
                self._say(f"  enrolled {len(self.enrolled.members)} identities under {self.out / 'identity'}: "
                          f"mutual TLS and access control")
            # one thread per UAV process: BLAS and OpenMP pools would multiply by 500
            for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
                os.environ.setdefault(var, "1")
            # the UAVs' fork server loads torch and the agent code while the routers and
            # the world start
            ctx = server.context()
            server.start()
            endpoints = self._start_routers()
            operator = load_identity(self._identity("operator")) if opts.secure else None
            session = zenoh.open(client_config(endpoints[:1], operator))
            g = self.errors.guard
            subs = [session.liveliness().declare_subscriber(self.keys.alive_all, g("alive", self._on_alive), history=True),
                    session.declare_subscriber(self.keys.ctl_progress, g("progress", self._on_ctl)),
                    session.declare_subscriber(self.keys.ctl_done, g("done", self._on_ctl))]
            world_cfg = {"run": self.run_id, "connect": endpoints[:1], "spec": spec.to_dict(), "out": str(self.out),
                         "clock": opts.clock, "ledger": to_dict(self._ledger), "control_key": self.control.private_hex,
                         "identity": self._identity("world")}
            _write_private(self.out / "world.json", json.dumps(world_cfg))
            self._write_state("starting", endpoints)
            self._popen("world", 0, ["-m", "sim_world", "--config", str(self.out / "world.json")])
            region_tokens = self._start_regional_servers(endpoints) if self.fl else set()
            region_tokens |= self._start_ledger_peers(endpoints)
            log_path = str(self.out / "logs" / "uavs.log")
            self._say(f"  starting {len(endpoints)} router(s), the world and {n} UAV processes")
            for i in range(n):
                if self.stop.is_set():
                    raise KeyboardInterrupt
                cfg = agent_config(spec, opts, i, self.run_id, (endpoints[i % len(endpoints)],), self._ledger,
                                   self._identity(uav_cn(i)), frozenset(self.byzantine), sc)
                c = Child("uav", i, server.spawn(ctx, cfg, log_path))
                self.children.append(c)
                self.uav_children[i] = c
            from multiprocessing import forkserver

            pids = {"launcher": os.getpid(), "forkserver": getattr(forkserver._forkserver, "_forkserver_pid", None),
                    "routers": [c.pid for c in self.children if c.role == "router"],
                    "regions": {c.label: c.pid for c in self.children if c.role == "region"},
                    "world": [c.pid for c in self.children if c.role == "world"],
                    "uavs": {str(i): c.pid for i, c in self.uav_children.items()}}
            (self.out / "pids.json").write_text(json.dumps(pids))
            timeout = opts.start_timeout_s or 30.0 + 0.3 * n
            expected = {("world", "0")} | {("uav", str(i)) for i in range(n)} | region_tokens
            self._wait_ready(expected, timeout, "processes")
            self._sample_pss()
            cpu0 = self._cpu_by_role()
            ready = sorted(int(i) for r, i in self.live if r == "uav")
            session.put(self.keys.ctl_start, wire.encode(wire.Start("launcher", tuple(ready)), self.control),
                        congestion_control=zenoh.CongestionControl.BLOCK)
            self._write_state("running", endpoints)
            bar = ProgressBar(spec.duration, quiet=opts.quiet)
            last_pss = time.monotonic()
            with self.cond:
                while self.done is None and not self.stop.is_set() and self.failure is None:
                    self._check_children()
                    if self.progress is not None:
                        p = self.progress
                        bar.update(p.t, f"alive {p.alive} reached {p.reached} collided {p.collided}")
                    if time.monotonic() - last_pss > 5.0:
                        self.cond.release()
                        try:
                            self._sample_pss()
                        finally:
                            self.cond.acquire()
                        last_pss = time.monotonic()
                    self.cond.wait(0.2)
            self._check_children()
            self._sample_pss()
            cpu1 = self._cpu_by_role()
            self.cpu = {r: round(cpu1[r] - cpu0.get(r, 0.0), 3) for r in cpu1}
            bar.close()
            if self.done is not None:
                reason = self.done.reason
            elif self.failure is not None:
                reason = "failed"
            else:
                reason = "interrupted"
                self._say("\ninterrupted: stopping every process")
            for s in subs:
                s.undeclare()
        except KeyboardInterrupt:
            reason = "interrupted"
            self._say("\ninterrupted: stopping every process")
        except RunError:
            reason = "failed"
            if self.failure is None:
                raise
        finally:
            self._terminate_all()
            if ctx is not None:
                server.stop_server()
            if session is not None:
                session.close()
            signals.restore()
        if reason == "interrupted":
            return {"end_reason": "interrupted", "out": str(self.out)}
        res = self._results(reason, time.monotonic() - t_begin)
        (self.out / "results.json").write_text(json.dumps(res, indent=1))
        if self.failure is not None:
            raise RunError(f"{self.failure}; what the run had until then is in {self.out / 'results.json'}, "
                           f"the processes' output in {self.out / 'logs'}")
        if opts.figures:
            from .figures import federated_figure, trajectory_figure

            trajectory_figure(self.out / "trajectory.npz", res, self.out / "trajectories.png")
            federated_figure(res, self.out / "federated.png")
        return res

    def _results(self, reason: str, wall: float) -> dict:
        path = self.out / "world_results.json"
        if path.exists():
            world = json.loads(path.read_text())
        elif self.failure is None:
            raise RunError(f"the world wrote no results ({path} missing); see {self.out / 'logs'}")
        else:
            world = results.partial_world(reason, self.progress, self.opts.clock, self.spec.uavs)
        procs = results.Processes(
            uav_pids={u: c.pid for u, c in self.uav_children.items()}, uav_pss=dict(self.pss),
            other_pss=dict(self.other_pss), cpu=dict(self.cpu),
            cpu_basis="user + system CPU of each role's processes from the start message to the end of the mission",
            deaths=self.deaths, killed_at_stop=self.killed_at_stop, stop_s=dict(self.stop_s), malformed=self.malformed,
            errors=self.errors.total, failure=self.failure)
        fl = results.fl_results(self.out, self.opts, self.byzantine, self.server_deaths) if self.fl else None
        ledger = (results.ledger_results(self.out, self.opts.ledger_peers, self._forkers(), self.deaths)
                  if self.opts.ledger_peers else None)
        return results.compose(self.out, world, {
            "run": self.run_id, "scenario": self.spec.scenario, "n_uavs": self.spec.uavs, "seed": self.spec.seed,
            "duration_s": self.spec.duration, "avoidance": self.opts.avoid,
            "stack": self.opts.stack if self.opts.avoid else "goal-seeking",
            "privacy_epsilon_per_m": self.opts.privacy_epsilon or None,
            "shield": self.opts.shield and self.opts.avoid, "spec": self.spec.to_dict()},
            procs, fl, ledger, wall)


def _write_private(path: Path, text: str) -> None:
    """A file only this user may read (it holds a key)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
