"""What every node's command line shares: :class:`RunOptions`, :class:`NodeConf`, scenario loading.

The world, leader and agent nodes take the same options (the launcher passes them
through with :func:`node_args`), load the scenario the same way
(:func:`load_node_scenario`: overrides applied, or the launcher's resolved
``.json``), and log and profile the same way (:func:`setup_logging`, :func:`profiled`).
:class:`RunOptions` are the options of a run that the launcher and every node share;
the launcher's own options add to them (``corral.launcher.LaunchConf``).

Configuration order: command line > environment > scenario > default
(:mod:`runtime.settings`).
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import tomllib
from dataclasses import dataclass, field
from typing import Callable

import msgspec

from netem.link import Impairments
from wire.overrides import with_overrides
from wire.scenario import Scenario, ScenarioError, load_scenario, upgrade_layout

from .bus import BusConf, add_bus_arguments, bus_conf_from_args
from .settings import Settings, resolve

__all__ = ["RunOptions", "NodeConf", "add_node_arguments", "node_conf_from_args", "node_args", "load_node_scenario",
           "setup_logging", "profiled", "DEFAULT_WAIT_TIMEOUT_S"]

# the bus layer's logger, the name these lines had before the split (log filters keyed on it keep working)
log = logging.getLogger("corral.bus")

DEFAULT_WAIT_TIMEOUT_S = 20.0


@dataclass(frozen=True)
class RunOptions:
    """Options of a run shared by the launcher and every node.

    Attributes
    ----------
    clock : str
        ``lockstep`` or ``realtime``.
    speed : float
        Realtime clock: simulated seconds per wall second.
    wait_timeout_s : float
        Longest a node waits for one input before it fails loudly (lockstep) or for the start.
    loss, duplicate, reorder, jitter_ms : float
        Extra netem impairments (seeded) on every link.
    agent_phase : str
        Realtime: ``spread`` (each follower steps in its own slot of the period) or ``tick``
        (every follower steps when the world's measurement arrives).
    rt_priority : int
        Realtime: ask for ``SCHED_FIFO`` at this priority for every node (0: the normal policy;
        without the privilege a node warns and runs under the normal policy).
    netem_faults : str
        A JSON file of scheduled network faults (:mod:`netem.faults`; ``corral soak`` writes it), or "".
    """

    clock: str = "lockstep"
    speed: float = 1.0
    wait_timeout_s: float = DEFAULT_WAIT_TIMEOUT_S
    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    jitter_ms: float = 0.0
    agent_phase: str = "spread"
    rt_priority: int = 0
    netem_faults: str = ""

    def impairments(self) -> Impairments:
        return Impairments(loss=self.loss, duplicate=self.duplicate, reorder=self.reorder,
                           jitter_s=self.jitter_ms / 1e3)


@dataclass(frozen=True)
class NodeConf:
    """Configuration of one world, leader or agent node.

    Attributes
    ----------
    scenario : str
        Scenario TOML path (``duration_s``/``seed``/``filter``/``barrier`` override it), or the
        ``.json`` the launcher writes: the exact resolved scenario every node of a run shares.
    run_id : str
        Key prefix chunk of the run (``corral/<run_id>/...``).
    bus : BusConf
        How to join the bus.
    options : RunOptions
        Clock, waits and impairments of the run.
    validate : bool
        Run the scenario's semantic checks (the launcher did them once: ``--prevalidated``).
    report_dir : str, optional
        Also write the end-of-run report there.
    """

    scenario: str
    run_id: str
    bus: BusConf
    options: RunOptions = field(default_factory=RunOptions)
    duration_s: float | None = None
    seed: int | None = None
    filter: str | None = None
    barrier: str | None = None
    validate: bool = True
    report_dir: str | None = None


#: the SCHED_FIFO priority a realtime run's nodes ask for unless told otherwise (world and router one
#: above).  Under the normal policy 14 processes on 2 cores time-share inside every tick; on a slow
#: host that tipped the paper scenario into 73 % misses where FIFO held (docs/soak.md).
REALTIME_RT_PRIORITY = 10
#: SCHED_FIFO priority of what runs beside the loops in a realtime run that asked for FIFO: the bus
#: recorder, and a restarted follower until its loop starts (imports, margins).  Below every loop, so it
#: takes only what they leave; above the normal policy, where a saturated host in a 1 h soak starved both
#: (rejoins of 40 s or never, the recorder +101 MB behind) once the host slowed down.
BESIDE_RT_PRIORITY = 1

def _priority(text: str) -> int:
    """``--rt-priority``: an integer 0-99 (SCHED_FIFO's range on Linux)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not 0 <= value <= 99:
        raise argparse.ArgumentTypeError(f"must be 0-99, got {value}")
    return value


def _positive(text: str) -> float:
    """A finite number > 0 (``--speed``)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def add_run_arguments(p: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """The options of :class:`RunOptions` (defaults None: the environment or the default decides)."""
    p.add_argument("--clock", choices=["lockstep", "realtime"], default=None,
                   help="lockstep (deterministic, as fast as possible) or realtime (wall-clock loops)")
    p.add_argument("--speed", type=_positive, default=None, help="realtime: simulated seconds per wall second")
    p.add_argument("--wait-timeout", type=float, default=None, help="seconds to wait for an input before failing")
    p.add_argument("--loss", type=float, default=0.0, help="netem: loss probability per message")
    p.add_argument("--duplicate", type=float, default=0.0, help="netem: duplication probability")
    p.add_argument("--reorder", type=float, default=0.0, help="netem: reordering probability")
    p.add_argument("--jitter-ms", type=float, default=0.0, help="netem: extra uniform delay in [0, jitter] ms")
    p.add_argument("--agent-phase", choices=["spread", "tick"], default="spread",
                   help="realtime: followers step in their own slot of the period (spread) or all on the tick")
    p.add_argument("--rt-priority", type=_priority, default=None, metavar="N",
                   help=f"realtime: SCHED_FIFO priority N (1-99) for every node when allowed, else a warning and the "
                        f"normal policy (default {REALTIME_RT_PRIORITY}; 0: the normal policy; lockstep: unused)")
    p.add_argument("--netem-faults", default="", metavar="FILE",
                   help="scheduled network faults (JSON list of netem.faults.NetFault; written by corral soak)")


def run_options_from_args(args: argparse.Namespace, env: Settings) -> RunOptions:
    """:class:`RunOptions` from the command line, then the environment, then the defaults."""
    d = RunOptions()
    clock = resolve(args.clock, env.clock, None, d.clock)
    rt = args.rt_priority if args.rt_priority is not None else (REALTIME_RT_PRIORITY if clock == "realtime" else 0)
    return RunOptions(
        clock=clock, speed=float(resolve(args.speed, env.speed, None, d.speed)),
        wait_timeout_s=float(resolve(args.wait_timeout, env.wait_timeout_s, None, d.wait_timeout_s)),
        loss=float(args.loss), duplicate=float(args.duplicate), reorder=float(args.reorder),
        jitter_ms=float(args.jitter_ms), agent_phase=args.agent_phase, rt_priority=int(rt) if clock == "realtime" else 0,
        netem_faults=args.netem_faults or "",
    )


def add_node_arguments(p: argparse.ArgumentParser) -> None:
    """The options every node takes (the launcher passes them through)."""
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--run-id", required=True, help="run id: key prefix corral/<run-id>/")
    add_run_arguments(p)
    p.add_argument("--duration", type=float, default=None)
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--filter", default=None)
    p.add_argument("--barrier", default=None)
    p.add_argument("--log-level", default="INFO")
    p.add_argument("--report-dir", default=None, help="also write the end-of-run report to DIR/<process>.msgpack")
    p.add_argument("--prevalidated", action="store_true",
                   help="skip the scenario's semantic checks (the launcher already ran them)")
    add_bus_arguments(p)


def node_conf_from_args(args: argparse.Namespace, env: Settings) -> NodeConf:
    return NodeConf(
        scenario=args.scenario, run_id=args.run_id, bus=bus_conf_from_args(args),
        options=run_options_from_args(args, env), duration_s=args.duration, seed=args.seed, filter=args.filter,
        barrier=args.barrier, validate=not args.prevalidated, report_dir=args.report_dir,
    )


def node_args(conf: NodeConf) -> list[str]:
    """The command-line options that give a node ``conf`` (minus the bus options)."""
    o = conf.options
    out = [conf.scenario, "--run-id", conf.run_id, "--clock", o.clock, "--speed", repr(o.speed),
           "--wait-timeout", repr(o.wait_timeout_s)]
    for flag, value in (("--duration", conf.duration_s), ("--seed", conf.seed), ("--filter", conf.filter),
                        ("--barrier", conf.barrier)):
        if value is not None:
            out += [flag, str(value)]
    for flag, value in (("--loss", o.loss), ("--duplicate", o.duplicate), ("--reorder", o.reorder),
                        ("--jitter-ms", o.jitter_ms)):
        if value:
            out += [flag, repr(value)]
    if o.agent_phase != RunOptions.agent_phase:
        out += ["--agent-phase", o.agent_phase]
    if o.clock == "realtime":  # always, 0 too: a node's own default (REALTIME_RT_PRIORITY) must not overrule it
        out += ["--rt-priority", str(o.rt_priority)]
    if o.netem_faults:
        out += ["--netem-faults", o.netem_faults]
    if not conf.validate:
        out.append("--prevalidated")
    if conf.report_dir:
        out += ["--report-dir", conf.report_dir]
    return out


def load_node_scenario(conf: NodeConf) -> Scenario:
    """The node's scenario with the overrides applied (raises :class:`ScenarioError`, one line)."""
    if conf.scenario.endswith(".json"):  # a scenario resolved (overrides applied, validated) by the launcher
        try:
            with open(conf.scenario, "rb") as f:
                sc = msgspec.json.decode(f.read(), type=Scenario)
        except (OSError, msgspec.DecodeError) as exc:
            raise ScenarioError(f"{conf.scenario}: {exc}") from None
    elif conf.validate:
        sc = load_scenario(conf.scenario)
    else:  # decoded and typed, but the (slow) semantic checks were done once by the launcher
        try:
            with open(conf.scenario, "rb") as f:
                raw = tomllib.load(f)
            upgrade_layout(raw, str(conf.scenario))
            sc = msgspec.convert(raw, Scenario, strict=True)
        except (OSError, tomllib.TOMLDecodeError, msgspec.ValidationError) as exc:
            raise ScenarioError(f"{conf.scenario}: {exc}") from None
    return with_overrides(sc, duration_s=conf.duration_s, seed=conf.seed, filter=conf.filter, barrier=conf.barrier)


def profiled(proc: str, fn: Callable[[], int], env: Settings) -> int:
    """Run ``fn``; under cProfile when ``proc`` is in ``CORRAL_PROFILE`` (stats to ``CORRAL_PROFILE_DIR``)."""
    if proc not in env.profile:
        return fn()
    import cProfile

    prof = cProfile.Profile()
    try:
        return prof.runcall(fn)
    finally:
        path = os.path.join(env.profile_dir or ".", f"{proc}.prof")
        prof.dump_stats(path)
        log.info("profile written to %s", path)


def setup_logging(level: str, proc: str) -> None:
    logging.basicConfig(level=level.upper(), format=f"%(asctime)s %(levelname)s {proc} %(name)s: %(message)s")
