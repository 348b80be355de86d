"""``hfgat world`` gathers a deployment's results: every UAV, regional server and ledger
peer that was live sends its signed report at the mission's end (``hfgat.report``), and
the world writes one ``results.json``, as ``hfgat run`` does for a local run.

A report is taken only from an enrolled member, under its own name, signed with its
enrolled key; anything else on the reports' keys is dropped and counted. What a member
reports of itself is its own word (a lie in its own name); a section that cannot be read
from the reports is marked so, never raised.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

from . import results, wire
from .control import ControlKey
from .errors import WireError
from .guard import CallbackErrors
from .keys import Keys
from .pki import Deployment, ledger_cn, region_cn, uav_cn

def reporting_members(dep: Deployment) -> set[str]:
    """The common names that report: UAVs, regional servers, ledger peers."""
    return {cn for cn in dep.members if cn.startswith(("uav-", "region-", "ledger-"))}


def member_of_token(keys: Keys, key: str) -> str | None:
    """The common name a liveliness token stands for (alive/uav/3 -> uav-3), or None."""
    try:
        role, ident = keys.parse_alive(key)
        if role == "uav":
            return uav_cn(int(ident))
        if role == "ledger":
            return ledger_cn(int(ident))
        if role == "region":
            r, k = ident.split(".")
            return region_cn(int(r), int(k))
    except (WireError, ValueError):
        pass
    return None


class Collector:
    """Watches the members' liveliness and takes their reports (its own Zenoh session's
    callbacks); ``wait`` returns once every member seen live has reported or gone."""

    def __init__(self, session, keys: Keys, dep: Deployment) -> None:
        self.keys, self.dep = keys, dep
        self.members = reporting_members(dep)
        self.cond = threading.Condition()
        self.seen: set[str] = set()
        self.live: set[str] = set()
        self.docs: dict[str, dict] = {}
        self.malformed = 0
        self.repeats = 0
        self.errors = CallbackErrors("world collector")
        self.subs = [session.declare_subscriber(keys.report_all, self.errors.guard("report", self._on_report)),
                     session.liveliness().declare_subscriber(keys.alive_all, history=True,
                                                             handler=self.errors.guard("alive", self._on_alive))]

    def _on_alive(self, sample) -> None:
        import zenoh

        cn = member_of_token(self.keys, str(sample.key_expr))
        if cn is None or cn not in self.members:
            return                      # routers, the world, or a name the deployment lacks
        with self.cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self.seen.add(cn)
                self.live.add(cn)
            else:
                self.live.discard(cn)
            self.cond.notify_all()

    def _on_report(self, sample) -> None:
        cn = self.keys.parse_report(str(sample.key_expr))
        try:
            if cn is None or cn not in self.members:
                raise WireError(f"a report on {str(sample.key_expr)!r:.80}: not an enrolled member's key")
            rep = wire.decode(sample.payload.to_bytes(), wire.Report,
                              verify=ControlKey(self.keys.base, self.dep.members[cn]))
            if rep.src != cn:
                raise WireError(f"a report from {rep.src!r:.40} on {cn}'s key")
            doc = rep.doc()
        except WireError:
            with self.cond:
                self.malformed += 1
            return
        with self.cond:
            if cn in self.docs:
                self.repeats += 1       # the first one counts
            else:
                self.docs[cn] = doc
            self.cond.notify_all()

    def wait(self, timeout_s: float) -> None:
        end = time.monotonic() + timeout_s
        with self.cond:
            while time.monotonic() < end and not all(cn in self.docs or cn not in self.live for cn in self.seen):
                self.cond.wait(0.2)

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()


def _facts(doc: dict) -> dict:
    """A report's process facts, kept only where they have the right types."""
    p = doc.get("process") if isinstance(doc.get("process"), dict) else {}
    ok = {"host": isinstance(p.get("host"), str) and len(p["host"]) <= 255,
          "pid": isinstance(p.get("pid"), int) and not isinstance(p.get("pid"), bool) and p["pid"] > 0,
          "cpu_s": isinstance(p.get("cpu_s"), (int, float)) and not isinstance(p.get("cpu_s"), bool)
          and 0 <= p["cpu_s"] < 1e9,
          "pss_mb": isinstance(p.get("pss_mb"), (int, float)) and not isinstance(p.get("pss_mb"), bool)
          and 0 <= p["pss_mb"] < 1e7}
    return {k: (p[k] if good else None) for k, good in ok.items()}


def write_results(out: Path, col: Collector, opts, spec, wall: float) -> dict:
    """Write the members' reports where a local run's processes write their results
    (regions/, ledger/, uavs/), then ``results.json`` from them and the world's."""
    with col.cond:
        docs, seen, live = dict(col.docs), set(col.seen), set(col.live)
    for cn, doc in docs.items():
        kind, *ids = cn.split("-")
        name = {"uav": ("uavs", cn), "region": ("regions", f"region{'.'.join(ids)}"),
                "ledger": ("ledger", cn)}[kind]
        (out / name[0]).mkdir(parents=True, exist_ok=True)
        (out / name[0] / f"{name[1]}.json").write_text(json.dumps(doc))
    world = json.loads((out / "world_results.json").read_text())
    facts = {cn: _facts(d) for cn, d in docs.items()}
    procs = results.Processes(cpu_basis="user + system CPU of each process over its whole life, as it reported",
                              malformed=col.malformed, errors=col.errors.total)
    hosts: dict[str, list[str]] = {}
    for cn, f in sorted(facts.items()):
        role = cn.split("-")[0]
        if f["cpu_s"] is not None:
            procs.cpu[role] = round(procs.cpu.get(role, 0.0) + f["cpu_s"], 3)
        if role == "uav":
            uav = int(cn.split("-")[1])
            procs.uav_pids[uav] = f["pid"]
            procs.uav_hosts[uav] = f["host"]
            procs.uav_pss[uav] = f["pss_mb"]
        elif f["pss_mb"] is not None:
            procs.other_pss[role] = procs.other_pss.get(role, 0.0) + f["pss_mb"]
        hosts.setdefault(f["host"] or "unknown", []).append(cn)
    procs.hosts = hosts
    for cn in sorted(seen - set(docs)):
        death = {"role": cn.split("-")[0], "id": cn, "pid": None, "sim_t": None,
                 "exit": "no report" + ("" if cn in live else "; its liveliness token ended")}
        if cn.startswith("uav-"):
            death["uav"] = int(cn.split("-")[1])
        procs.deaths.append(death)
    fl = _section(lambda: results.fl_results(out, opts, [], []) if any(c.startswith("region-") for c in docs)
                  else None)
    ledger = _section(lambda: results.ledger_results(out, col.dep.ledger_peers, set(), procs.deaths)
                      if col.dep.ledger_peers else None)
    stacks = sorted({str(d.get("stack"))[:20] for cn, d in docs.items() if cn.startswith("uav-")})
    res = results.compose(out, world, {
        "run": col.keys.run, "scenario": spec.scenario, "n_uavs": spec.uavs, "seed": spec.seed,
        "duration_s": spec.duration, "avoidance": opts.avoid,
        "stack": stacks[0] if len(stacks) == 1 else "mixed: " + ", ".join(stacks) if stacks else None,
        "privacy_epsilon_per_m": opts.privacy_epsilon or None,
        "shield": sorted({bool(d.get("shield")) for cn, d in docs.items() if cn.startswith("uav-")}) == [True],
        "spec": spec.to_dict()}, procs, fl, ledger, wall)
    res["reports"] = {"members_seen_live": len(seen), "received": len(docs), "missing": sorted(seen - set(docs)),
                      "malformed": col.malformed, "repeats": col.repeats,
                      "basis": "every UAV, regional server and ledger peer whose liveliness token the world saw "
                               "sends one signed report at the mission's end; the world waited for those"}
    (out / "results.json").write_text(json.dumps(res, indent=1))
    return res


def _section(build):
    """A results section built from the reports, or why it could not be read (a member
    may report anything in its own name)."""
    try:
        return build()
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
        return {"unreadable": f"{type(exc).__name__}: {exc}"[:200]}
