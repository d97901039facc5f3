"""``corral soak SCENARIO --duration 2h --nemesis all --seed N --out DIR``: a run under a seeded fault schedule.

The run is the Zenoh transport's (every node a process, a router, the recorder) with the
realtime clock by default; :mod:`corral.soak.schedule` draws the faults, the
:class:`~corral.soak.inject.Injector` applies and heals them on the running processes,
and after the run :mod:`corral.soak.verdict` checks the invariants.  Writes
``DIR/soak.json``, ``DIR/soak.md``, ``DIR/soak.png`` (and the run directory of
``corral run``); exit status 0 when every invariant held, 1 naming the broken ones,
2 for bad arguments or a bad scenario.

Refused, with the reason: ``kill`` with ``--clock lockstep`` (a restarted controller has no
past: the run would no longer be the in-process run the lockstep clock promises), and
``--secure`` (the rogue session of ``garbage`` would be refused by the router's access
control, and the netem plan needs no control key: soak keeps to the plain bus).  The world
itself is never killed: it is the plant simulator -- the truth a soak measures against --
and the only process that can brake a plant; a restarted world would be a new experiment.
"""

from __future__ import annotations

import argparse
import json
import logging
import re
import sys
from pathlib import Path

import msgspec

from runtime.conf import _priority
from wire.jsonsafe import json_safe
from wire.overrides import with_overrides
from wire.scenario import ScenarioError, load_scenario

__all__ = ["main", "parse_duration"]

log = logging.getLogger("corral.soak")


#: a soak tests a real-time swarm: its nodes ask for SCHED_FIFO by default.  Without it, 14
#: processes at 50 Hz on 2 cores time-share at every tick (agents preempting each other mid-step);
#: 60 s soaks on this 2-core machine: 3 of 3 failed (s < 0, 11-24 k misses) under the
#: normal policy, 3 of 3 passed (374-2312 misses, no slip) with it.
SOAK_RT_PRIORITY = 10


def parse_duration(text: str) -> float:
    """``2h``, ``90m``, ``60s`` or ``60`` -> seconds; ``ValueError`` otherwise."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*([hms]?)\s*", text)
    if not m or float(m.group(1)) <= 0:
        raise ValueError(f"--duration {text!r}: expected a positive number with an optional h/m/s unit")
    return float(m.group(1)) * {"h": 3600.0, "m": 60.0, "s": 1.0, "": 1.0}[m.group(2)]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="corral soak", description=__doc__.split("\n")[0])
    p.add_argument("scenario")
    p.add_argument("--duration", default="60s", help="simulated time: 2h, 90m, 60s (default 60s)")
    p.add_argument("--nemesis", default="all", help="all, or a comma list of kill,pause,loss,delay_spike,duplicate,"
                   "reorder,partition,clock_offset,garbage,disk_full,recorder_kill")
    p.add_argument("--seed", type=int, default=0, help="seed of the fault schedule (and of its netem draws)")
    p.add_argument("--out", required=True)
    p.add_argument("--clock", choices=["realtime", "lockstep"], default="realtime")
    p.add_argument("--speed", type=float, default=1.0, help="realtime: simulated seconds per wall second")
    p.add_argument("--rt-priority", type=_priority, default=SOAK_RT_PRIORITY, metavar="N",
                   help="realtime: SCHED_FIFO priority N for every node (world and router N+1) when the process "
                        f"may have it (root, CAP_SYS_NICE; else a warning and the normal policy); default "
                        f"{SOAK_RT_PRIORITY}, 0 for the normal policy")
    p.add_argument("--quiet", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    from .soak.schedule import build_schedule, net_plan, parse_nemeses

    try:
        duration_s = parse_duration(args.duration)
        nemeses = parse_nemeses(args.nemesis)
        sc = with_overrides(load_scenario(args.scenario), duration_s=duration_s)
        if args.clock == "lockstep" and "kill" in nemeses:
            raise ValueError("--nemesis kill needs --clock realtime: a restarted controller has no past, so a "
                             "lockstep run could no longer be the in-process run it promises (drop kill, or run realtime)")
        faults = build_schedule(args.seed, duration_s, nemeses, sc)
    except (ValueError, ScenarioError) as exc:
        print(f"corral soak: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "soak-schedule.json").write_text(json.dumps([msgspec.to_builtins(f) for f in faults], indent=1))
    plan = out / "netem-faults.json"
    plan.write_bytes(msgspec.json.encode(net_plan(faults, sc.run.control_period_s, args.seed)))
    return run_soak(sc, args, faults, nemeses, duration_s, plan)


def run_soak(sc, args: argparse.Namespace, faults: list, nemeses: list[str], duration_s: float, plan: Path) -> int:
    from corral.launcher import LaunchConf, launch
    from runtime.conf import RunOptions

    from .soak.evidence import gather
    from .soak.inject import Injector
    from .soak.report import print_table, write_markdown, write_plot
    from .soak.verdict import fault_rows, invariants

    out = Path(args.out)
    opts = RunOptions(clock=args.clock, speed=args.speed, netem_faults=str(plan.resolve()),
                      rt_priority=args.rt_priority if args.clock == "realtime" else 0)
    inj = Injector(sc, faults, speed=args.speed)
    log.info("soak: %d faults over %g s (%s clock); schedule in %s", len(faults), duration_s, args.clock,
             out / "soak-schedule.json")
    try:
        summary = launch(sc, LaunchConf(options=opts), args.scenario, out, quiet=args.quiet, hooks=inj)
    finally:
        inj.close()
    t0_wall = inj.st.t0_wall if hasattr(inj, "st") else 0.0
    ev = gather(out, faults, inj, sc.run.control_period_s, duration_s, t0_wall, args.speed)
    rows = fault_rows(ev)
    inv, violations = invariants(ev, rows)
    run_status = (ev.summary.get("status") or "failed") if summary is not None else "failed"
    inv["run_completed"] = summary is not None
    if summary is None:
        violations.insert(0, f"run_completed: the run failed: {ev.summary.get('failure') or 'see the logs'}")
    unhealed = [a.fault.kind for a in inj.done if not a.healed_wall]
    inv["all_healed"] = not unhealed and len(inj.done) == len(faults)
    if not inv["all_healed"]:
        violations.append(f"all_healed: {len(inj.done)}/{len(faults)} faults applied, not healed: {unhealed}")
    doc = {"scenario": args.scenario, "duration_s": duration_s, "clock": args.clock, "seed": args.seed,
           "nemeses": nemeses, "run_status": run_status, "run_failure": ev.summary.get("failure"),
           "faults": rows, "invariants": inv, "violations": violations,
           "applied": [{"kind": a.fault.kind, "target": a.fault.target, "applied_wall": a.applied_wall,
                        "healed_wall": a.healed_wall, "note": a.note, "puts": a.puts} for a in inj.done],
           "rss_mb": inj.rss, "garbage_puts": ev.garbage_puts, "progress_gap_s": round(inj.progress_gap_s, 3)}
    (out / "soak.json").write_text(json.dumps(json_safe(doc), indent=1, allow_nan=False))
    write_markdown(out / "soak.md", doc, ev)
    write_plot(out / "soak.png", ev)
    if not args.quiet:
        print_table(doc)
    if violations:
        broken = ", ".join(name for name, ok in inv.items() if not ok)
        print(f"corral soak: invariant(s) broken: {broken}; see {out / 'soak.md'}", file=sys.stderr)
        return 1
    print(f"corral soak: {len(rows)} faults, every invariant held; {out / 'soak.md'}")
    return 0
