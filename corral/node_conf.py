"""What every node's command line shares: :class:`NodeConf`, its options, scenario loading.

The world, leader and agent nodes take the same options (the launcher passes
them through with :func:`node_args`), load the scenario the same way
(:func:`load_node_scenario`: overrides applied, or the launcher's resolved
``.json``), and log and profile the same way (:func:`setup_logging`,
:func:`profiled`).
"""

from __future__ import annotations

import argparse
import logging
import os
from dataclasses import dataclass
from typing import Callable

from .bus import BusConf, add_bus_arguments, bus_conf_from_args

__all__ = ["NodeConf", "add_node_arguments", "node_conf_from_args", "node_args", "load_node_scenario",
           "setup_logging", "profiled"]

# the bus layer's logger, the name these lines had before the split (log filters keyed on it keep working)
log = logging.getLogger("corral.bus")


@dataclass(frozen=True)
class NodeConf:
    """Configuration shared by the world, leader and agent nodes.

    Attributes
    ----------
    scenario : str
        Scenario TOML path (``duration_s``/``seed``/``filter``/``barrier`` override it), or the
        ``.json`` the launcher writes: the exact resolved scenario every node of a run shares.
    run_id : str
        Key prefix chunk of the run (``corral/<run_id>/...``).
    clock : str
        ``lockstep`` or ``realtime``.
    speed : float
        Realtime clock: simulated seconds per wall second.
    wait_timeout_s : float
        Longest a node waits for one input before it fails loudly (lockstep) or for the start.
    loss, duplicate, reorder, jitter_ms : float
        Extra netem impairments (seeded) on every link.
    """

    scenario: str
    run_id: str
    bus: BusConf
    clock: str = "lockstep"
    speed: float = 1.0
    wait_timeout_s: float = 20.0
    duration_s: float | None = None
    seed: int | None = None
    filter: str | None = None
    barrier: str | None = None
    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    jitter_ms: float = 0.0
    validate: bool = True
    report_dir: str | None = None


def add_node_arguments(p: argparse.ArgumentParser) -> None:
    """The options every node takes (the launcher passes them through)."""
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--run-id", required=True, help="run id: key prefix corral/<run-id>/")
    p.add_argument("--clock", choices=["lockstep", "realtime"], default="lockstep")
    p.add_argument("--speed", type=float, default=1.0, help="realtime: simulated seconds per wall second")
    p.add_argument("--wait-timeout", type=float, default=20.0, help="seconds to wait for an input before failing")
    p.add_argument("--duration", type=float, default=None)
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--filter", default=None)
    p.add_argument("--barrier", default=None)
    p.add_argument("--loss", type=float, default=0.0, help="netem: loss probability per message")
    p.add_argument("--duplicate", type=float, default=0.0, help="netem: duplication probability")
    p.add_argument("--reorder", type=float, default=0.0, help="netem: reordering probability")
    p.add_argument("--jitter-ms", type=float, default=0.0, help="netem: extra uniform delay in [0, jitter] ms")
    p.add_argument("--log-level", default="INFO")
    p.add_argument("--report-dir", default=None, help="also write the end-of-run report to DIR/<process>.msgpack")
    p.add_argument("--prevalidated", action="store_true",
                   help="skip the scenario's semantic checks (the launcher already ran them)")
    add_bus_arguments(p)


def node_conf_from_args(args: argparse.Namespace) -> NodeConf:
    return NodeConf(
        scenario=args.scenario, run_id=args.run_id, bus=bus_conf_from_args(args), clock=args.clock,
        speed=float(args.speed), wait_timeout_s=float(args.wait_timeout), duration_s=args.duration, seed=args.seed,
        filter=args.filter, barrier=args.barrier, loss=args.loss, duplicate=args.duplicate, reorder=args.reorder,
        jitter_ms=args.jitter_ms, validate=not args.prevalidated, report_dir=args.report_dir,
    )


def node_args(conf: NodeConf) -> list[str]:
    """The command-line options that give a node ``conf`` (minus the bus options)."""
    out = [conf.scenario, "--run-id", conf.run_id, "--clock", conf.clock, "--speed", repr(conf.speed),
           "--wait-timeout", repr(conf.wait_timeout_s)]
    for flag, value in (("--duration", conf.duration_s), ("--seed", conf.seed), ("--filter", conf.filter),
                        ("--barrier", conf.barrier)):
        if value is not None:
            out += [flag, str(value)]
    for flag, value in (("--loss", conf.loss), ("--duplicate", conf.duplicate), ("--reorder", conf.reorder),
                        ("--jitter-ms", conf.jitter_ms)):
        if value:
            out += [flag, repr(value)]
    if not conf.validate:
        out.append("--prevalidated")
    if conf.report_dir:
        out += ["--report-dir", conf.report_dir]
    return out


def load_node_scenario(conf: NodeConf):  # -> tuple[Scenario, Impairments]
    """The scenario with the overrides applied, and the netem impairments."""
    from corral.run_cli import apply_overrides
    from netem.link import Impairments
    from wire.scenario import Scenario, ScenarioError, load_scenario

    ns = argparse.Namespace(duration=conf.duration_s, seed=conf.seed, filter=conf.filter, barrier=conf.barrier)
    if conf.scenario.endswith(".json"):  # a scenario resolved (overrides applied, validated) by the launcher
        import msgspec

        try:
            with open(conf.scenario, "rb") as f:
                sc = msgspec.json.decode(f.read(), type=Scenario)
        except (OSError, msgspec.DecodeError) as exc:
            raise ScenarioError(f"{conf.scenario}: {exc}") from None
    elif conf.validate:
        sc = load_scenario(conf.scenario)
    else:  # decoded and typed, but the (slow) semantic checks were done once by the launcher
        import tomllib

        import msgspec

        try:
            with open(conf.scenario, "rb") as f:
                sc = msgspec.convert(tomllib.load(f), Scenario, strict=True)
        except (OSError, tomllib.TOMLDecodeError, msgspec.ValidationError) as exc:
            raise ScenarioError(f"{conf.scenario}: {exc}") from None
    sc = apply_overrides(sc, ns)
    imp = Impairments(loss=conf.loss, duplicate=conf.duplicate, reorder=conf.reorder, jitter_s=conf.jitter_ms / 1e3)
    return sc, imp


def profiled(proc: str, fn: Callable[[], int]) -> int:
    """Run ``fn``; with CORRAL_PROFILE=<proc>[,<proc>...] under cProfile (stats to CORRAL_PROFILE_DIR)."""
    wanted = os.environ.get("CORRAL_PROFILE", "")
    if proc not in wanted.split(","):
        return fn()
    import cProfile

    prof = cProfile.Profile()
    try:
        return prof.runcall(fn)
    finally:
        path = os.path.join(os.environ.get("CORRAL_PROFILE_DIR", "."), f"{proc}.prof")
        prof.dump_stats(path)
        log.info("profile written to %s", path)


def setup_logging(level: str, proc: str) -> None:
    logging.basicConfig(level=level.upper(), format=f"%(asctime)s %(levelname)s {proc} %(name)s: %(message)s")
