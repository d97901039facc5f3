"""``corral run SCENARIO --transport zenoh``: every node as its own OS process.

The launcher starts the world (which listens on a free loopback port it picks),
one ``leaders`` process and one process per follower (which listen on ephemeral
loopback ports and connect to the world; gossip links them into a full mesh),
then joins the bus itself to follow the progress and collect each process's
report.  A bus recorder (:mod:`corral.record.bus_recorder`) records every message
of the run into ``DIR/recording.mcap``; the world waits for its liveliness token
before tick 0 (and writes only ``run.rrd`` itself).  The recorder is supervised but
non-fatal once the run has started: if it dies, the run goes on and the launcher
warns (``summary["recorder"]``).  Logs go to ``DIR/logs/<process>.log``; the run directory gets the same
``summary.json`` as the in-process run plus ``messages`` {sent, delivered,
dropped, rejected}, ``deadline_misses`` and per-process details, and
``delays.npz`` (every recorded per-message delay).

On Ctrl-C, on a child that dies, or on timeout it publishes ``abort``, gives the
children a bounded grace period to report and exit, then terminates and finally
kills their process groups -- and says which process failed and why.  Children
also get ``PR_SET_PDEATHSIG`` so that they die with the launcher.

This module decides what runs and when the run is over; starting, signalling and
stopping one child is :mod:`corral.processes`, what the launcher hears on the bus and
the summary it builds from it is :mod:`corral.run_summary`.

``--secure`` (implies ``--bus router``): every link is mutual TLS with one
certificate per process (generated into ``DIR/pki/`` by :mod:`corral.pki`, or taken
from ``--pki DIR``), and the router enforces the run's access control
(:mod:`runtime.acl`, written to ``DIR/acl.json``), counting what it denies.
While a run is on, ``DIR/bus.json`` names the router's endpoints (``ended_at`` is set
when it is over).  See ``docs/security.md``.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import secrets
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import msgspec

from runtime.acl import acl_config
from runtime.bus import BusConf, free_port, open_bus, tls_conf
from runtime.conf import BESIDE_RT_PRIORITY, NodeConf, RunOptions, add_run_arguments, node_args, run_options_from_args
from runtime.dataflow import launcher_flow
from runtime.node import Node
from runtime.settings import Settings, resolve
from wire.derived import n_ticks
from wire.keys import agent_proc, group_proc
from wire.scenario import Scenario

from .pki import Pki, ensure_pki, run_names
from .processes import Child, shutdown
from .record.bus_recorder import recorder_command
from .run_summary import RunState, build_summary, read_report_files, security_summary, write_delays

__all__ = ["LaunchConf", "add_zenoh_arguments", "conf_from_args", "launch", "run_zenoh_cli"]

log = logging.getLogger("corral.launcher")

RECORDER = "recorder"  # the bus recorder's process name (and liveliness token corral/<run>/alive/recorder)
ROUTER = "router"  # the Zenoh router of --bus router
#: Zenoh's runtimes in a node (one link to the router, a handful of messages a tick): one worker thread
#: each instead of one per core -- fewer thread wake-ups per message (docs/transport.md); a ZENOH_RUNTIME
#: of the user's own wins, and the router keeps Zenoh's default (it serves every link)
NODE_ZENOH_RUNTIME = ("(rx: (worker_threads: 1), tx: (worker_threads: 1), app: (worker_threads: 1), "
                      "net: (worker_threads: 1), acc: (worker_threads: 1))")
#: processes that are infrastructure, not nodes: no report, not in summary["processes"]
SERVICES = (RECORDER, ROUTER)
RECORDER_WAIT_S = 10.0  # after the others exited: time for the recorder to finish recording.mcap by itself
AGENT_NICE = 5  # realtime: agents yield the CPU to the world (CORRAL_AGENT_NICE)


class LaunchHooks(Protocol):
    """What a supervisor on top of the launcher (``corral soak``) is told and asked during a run."""

    def attach(self, kids: list[Child], node: Node, st: RunState, out: Path) -> None:
        """The children are started (``kids`` is the launcher's list: a restarted child replaces its entry)."""

    def poll(self) -> None:
        """Called every ~50 ms of the launcher's loop."""

    def excused(self, child: Child) -> bool:
        """Whether ``child``'s death was caused by the supervisor (and is its to heal), not a failure."""


@dataclass(frozen=True)
class LaunchConf:
    """What the launcher needs beyond the scenario: the run's options and its own."""

    options: RunOptions = field(default_factory=RunOptions)
    timeout_s: float | None = None
    log_level: str = "INFO"
    viewer: str = "none"
    viewer_url: str | None = None
    agent_nice: int = AGENT_NICE
    bus: str = "router"  # router: every node a client of one router process; peer: a mesh of peers
    secure: bool = False  # mutual TLS on every link and the router's access control (implies bus="router")
    pki_dir: str | None = None  # certificates to use (default: generate DIR/pki/)
    acl_audit: bool = True  # secure: the router traces its ACL decisions and counts the denied messages
    record_decimate: tuple[str, ...] | None = None  # the bus recorder's KEY=N rules (None: its default; ("none",): all)
    agents_per_process: int = 1  # followers hosted per agent process (scale; 1: every follower its own process)


def add_zenoh_arguments(p: argparse.ArgumentParser) -> None:
    """Options of the Zenoh transport (for ``corral run``'s parser)."""
    g = p.add_argument_group("zenoh transport")
    add_run_arguments(g)
    g.add_argument("--timeout", type=float, default=None, help="abort the run after this many wall seconds")
    g.add_argument("--bus", choices=["router", "peer"], default=None,
                   help="router: the launcher starts a Zenoh router and every node is its client (default); "
                   "peer: the nodes form a mesh of peers around the world")
    g.add_argument("--secure", action="store_true",
                   help="mutual TLS on every link (a certificate per process) and the router's access control "
                   "(deny by default; implies --bus router; docs/security.md)")
    g.add_argument("--pki", default=None, metavar="DIR",
                   help="--secure: take ca.crt and <process>.crt/.key from DIR (default: generate OUT/pki/)")
    g.add_argument("--agents-per-process", type=int, default=1, metavar="K",
                   help="host K followers per agent process (one session, a thread each; for scale -- the "
                   "default 1 is one process per follower; not with --secure)")
    g.add_argument("--no-acl-audit", action="store_true",
                   help="--secure: do not trace the router's access-control decisions (no denied count)")
    g.add_argument("--record-decimate", action="append", default=None, metavar="KEY=N",
                   help="bus recorder: keep every N-th message on KEY (relative to corral/<run>/, repeatable; "
                   "'none' records everything; default: the recorder's, docs/observability.md)")


def conf_from_args(args: argparse.Namespace, env: Settings) -> LaunchConf:
    """The launcher's configuration: command line > environment > default."""
    return LaunchConf(
        options=run_options_from_args(args, env),
        timeout_s=resolve(args.timeout, env.timeout_s, None, None),
        log_level=resolve(None, env.node_log_level, None, "INFO"),
        viewer=args.viewer or "none", viewer_url=args.viewer_url,
        agent_nice=resolve(None, env.agent_nice, None, AGENT_NICE),
        bus=args.bus or "router", secure=bool(args.secure),  # --secure --bus peer: check_conf refuses it
        pki_dir=args.pki, acl_audit=not args.no_acl_audit,
        record_decimate=tuple(args.record_decimate) if args.record_decimate else None,
        agents_per_process=int(args.agents_per_process),
    )


def check_conf(conf: LaunchConf) -> str:
    """A one-line reason why ``conf`` cannot run, or ""."""
    if conf.secure and conf.bus != "router":
        return "--secure needs --bus router (every link to one router that enforces the access control)"
    if conf.pki_dir and not conf.secure:
        return "--pki is for --secure runs"
    if conf.agents_per_process < 1:
        return f"--agents-per-process must be >= 1, got {conf.agents_per_process}"
    if conf.secure and conf.agents_per_process > 1:
        return ("--agents-per-process > 1 cannot be --secure: certificates and access control are per process "
                "(a process holding several followers' keys is what the ACL keeps apart)")
    return ""


def _tls_args(pki: Pki | None, name: str) -> list[str]:
    return [] if pki is None else ["--pki", str(pki.dir), "--cert-name", name]


def _children(sc: Scenario, nconf: NodeConf, port: int, out: Path, conf: LaunchConf, viewer: list[str],
              pki: Pki | None = None) -> list[Child]:
    py = [sys.executable, "-m", "corral.cli"]
    base = node_args(nconf) + ["--log-level", conf.log_level]
    endpoint = f"{'tls' if pki else 'tcp'}/127.0.0.1:{port}"
    logs = out / "logs"
    kids = []
    if conf.bus == "router":  # the router listens; every node, the world included, is its client
        secure = []
        if pki is not None:
            secure = _tls_args(pki, ROUTER) + ["--acl", str(out / "acl.json")]
            if conf.acl_audit:
                secure += ["--acl-log", "--acl-count", str(logs / "router-acl.json")]
        # every message passes the router: with the world, above the followers' loops
        rt = ["--rt-priority", str(min(nconf.options.rt_priority + 1, 99))] if nconf.options.rt_priority else []
        kids.append(Child(ROUTER, py + ["router", "--listen", endpoint, "--log-level", conf.log_level] + secure + rt,
                          logs / f"{ROUTER}.log"))
        world_bus = node_bus = ["--mode", "client", "--connect", endpoint]
    else:  # the world listens; the others are peers that connect to it and find each other by gossip
        world_bus = ["--listen", endpoint]
        node_bus = ["--listen", "tcp/127.0.0.1:0", "--connect", endpoint]
    # the world waits for the recorder's liveliness token before tick 0, so recording.mcap misses nothing
    zenv = None if os.environ.get("ZENOH_RUNTIME") else {"ZENOH_RUNTIME": NODE_ZENOH_RUNTIME}
    kids.append(Child("world", py + ["world"] + base + world_bus + _tls_args(pki, "world")
                      + ["--out", str(out), "--expect-alive", RECORDER, "--no-mcap"] + viewer, logs / "world.log",
                      env=zenv))
    rec_bus = (["--mode", "client"] if conf.bus == "router" else []) + _tls_args(pki, RECORDER)
    kids.append(Child(RECORDER, recorder_command(nconf.run_id, out, endpoint, conf.log_level,
                                                      decimate=conf.record_decimate) + rec_bus
                      + ["--scenario", nconf.scenario, "--dt", repr(sc.run.control_period_s)]
                      + (["--rt-priority", str(BESIDE_RT_PRIORITY)] if nconf.options.rt_priority else []),
                      logs / f"{RECORDER}.log"))
    kids.append(Child("leaders", py + ["world", "--leaders", "all"] + base + node_bus + _tls_args(pki, "leaders"),
                      logs / "leaders.log", env=zenv))
    # realtime: the plant simulator (world) keeps its rate first; overloaded controllers degrade
    nice = conf.agent_nice if nconf.options.clock == "realtime" else 0
    per = max(1, conf.agents_per_process)
    ids = sc.follower_ids
    for group in (ids[i:i + per] for i in range(0, len(ids), per)):
        name = agent_proc(group[0]) if len(group) == 1 else group_proc(group)
        id_args = [a for fid in group for a in ("--id", str(fid))]
        kids.append(Child(name, py + ["agent", *id_args] + base + node_bus + _tls_args(pki, name),
                          logs / f"{name}.log", nice=nice, members=tuple(agent_proc(f) for f in group), env=zenv))
    return kids


def _secure_setup(sc: Scenario, conf: LaunchConf, out: Path, run_id: str) -> Pki | None:
    """The run's certificates (generated into DIR/pki/, or checked in --pki) and DIR/acl.json; None
    (message on stderr) when the given PKI lacks a file."""
    names = run_names(sc.follower_ids)
    if conf.pki_dir:
        pki = Pki(Path(conf.pki_dir).resolve())
        missing = pki.missing(names)
        if missing:
            print(f"corral: --pki {conf.pki_dir}: missing {', '.join(missing[:3])}"
                  + (f" and {len(missing) - 3} more" if len(missing) > 3 else "")
                  + " (issue them with `corral pki`)", file=sys.stderr)
            return None
    else:
        pki = ensure_pki((out / "pki").resolve(), names)
    (out / "acl.json").write_text(json.dumps(acl_config(sc, run_id), indent=1))
    return pki


def _cpu_s(child: Child) -> float | None:
    """CPU seconds (user + system, every thread) a running child has used, from /proc; None if unknown."""
    if child.proc is None or child.poll() is not None:
        return None
    try:
        with open(f"/proc/{child.proc.pid}/stat", encoding="ascii") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def _write_bus_json(out: Path, run_id: str, endpoint: str, pki: Pki | None, started_at: float | None = None,
                    ended_at: float | None = None) -> None:
    """DIR/bus.json: where the run's router is (for tools that join the run), and whether it is still on."""
    path = out / "bus.json"
    doc = json.loads(path.read_text()) if ended_at is not None and path.is_file() else {}
    doc.update({"run_id": run_id, "endpoints": [endpoint], "mode": "client", "tls": pki is not None,
                "pki": str(pki.dir) if pki else None, "ca": str(pki.ca) if pki else None,
                "acl": str(out / "acl.json") if pki else None, "keys": f"corral/{run_id}/**"})
    if started_at is not None:
        doc.update(started_at=started_at, ended_at=None, on=True)
    if ended_at is not None:
        doc.update(ended_at=ended_at, on=False)
    path.write_text(json.dumps(doc, indent=1))


def _await_world(node: Node, st: RunState, kids: list[Child], name: str, timeout_s: float = 10.0) -> None:
    """Give the world a moment to notice the lost agent (and brake its plant) before aborting."""
    world = next(c for c in kids if c.name == "world")
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and world.poll() is None and not st.world_abort \
            and not any(name in why for why in st.lost):
        st.pump(node)


def launch(sc: Scenario, conf: LaunchConf, scenario_path: str, out: Path, quiet: bool = False,
           run_id: str | None = None, port: int | None = None, hooks: LaunchHooks | None = None) -> dict | None:
    """Run ``sc`` as processes; returns the summary, or None when the run failed (message on stderr).

    ``run_id`` and ``port`` (the world's loopback port) are chosen when not given; ``hooks``: a
    supervisor that injects faults and heals them (:class:`LaunchHooks`, ``corral soak``).
    """
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from .output import write_run

    problem = check_conf(conf)
    if problem:
        print(f"corral: {problem}", file=sys.stderr)
        return None
    out.mkdir(parents=True, exist_ok=True)
    (out / "logs").mkdir(exist_ok=True)
    (out / "reports").mkdir(exist_ok=True)
    for stale in [*(out / "reports").glob("*.msgpack"), *(out / "reports").glob("*.detect.json")]:
        stale.unlink()
    run_id = run_id or f"r{os.getpid()}x{secrets.token_hex(3)}"
    port = port or free_port()
    # every node reads the exact scenario this process resolved (overrides applied): no re-reading of a
    # TOML file that may have changed since, no override that a node could miss
    resolved = out / "scenario.resolved.json"
    resolved.write_bytes(msgspec.json.encode(sc))
    opts = conf.options
    nconf = NodeConf(scenario=str(resolved), run_id=run_id, bus=BusConf(), options=opts, validate=False,
                     report_dir=str(out / "reports"))
    n = n_ticks(sc)
    timeout_s = conf.timeout_s or (90.0 + (2.0 * sc.run.duration_s if opts.clock == "lockstep"
                                           else 1.5 * sc.run.duration_s / opts.speed))
    viewer = ["--viewer", conf.viewer] + (["--viewer-url", conf.viewer_url] if conf.viewer_url else [])
    pki = _secure_setup(sc, conf, out, run_id) if conf.secure else None
    if conf.secure and pki is None:
        return None
    kids = _children(sc, nconf, port, out, conf, viewer, pki)
    endpoint = f"{'tls' if pki else 'tcp'}/127.0.0.1:{port}"
    t_start = time.monotonic()
    if kids[0].name == ROUTER:  # a client's session opens only once its router answers
        kids[0].start()
        _write_bus_json(out, run_id, endpoint, pki, started_at=time.time())
    bus = open_bus(BusConf(mode="client" if conf.bus == "router" else "peer", listen=(), connect=(endpoint,),
                           tls=tls_conf(str(pki.dir), "launcher") if pki else None))
    node = Node("launcher", run_id, bus, max_bytes=64 << 20)
    for inp in launcher_flow(node.keys).subs:  # the run's dataflow: the reports and the world's ctl
        node.inbound.subscribe(inp.key, inp.tag)
    st = RunState()
    failure = ""
    try:
        for c in kids:
            if c.proc is None:
                c.start()
        log.info("run %s: %d processes, %s on %s%s", run_id, len(kids),
                 "router" if conf.bus == "router" else "world", endpoint, " (mutual TLS, access control)" if pki else "")
        if hooks is not None:
            hooks.attach(kids, node, st, out)
        with Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total} ticks"),
                      TimeElapsedColumn(), TimeRemainingColumn(), disable=quiet, transient=False) as bar:
            task = bar.add_task(f"zenoh {opts.clock} {len(kids)} procs", total=n)
            while True:
                item = node.inbound.get(0.05)
                while item is not None:
                    st.handle(node, *item)
                    item = node.inbound.get(0)
                bar.update(task, completed=st.progress[0], total=st.progress[1])
                if hooks is not None:
                    hooks.poll()
                # the recorder is fatal only before tick 0 (the world would wait for it); later, a warning
                crashed = [c for c in kids if c.poll() not in (None, 0) and not (c.name == "world" and st.world_abort)
                           and not (c.name == RECORDER and st.started) and not (hooks and hooks.excused(c))]
                crashed += [c for c in kids if c.name == ROUTER and c.poll() is not None and c not in crashed]
                if crashed:
                    first = min(crashed, key=lambda c: c.ended_at)
                    failure = f"{first.name} (pid {first.proc.pid if first.proc else '?'}) {first.cause()}"
                    if first.name.startswith("agent-"):
                        _await_world(node, st, kids, first.name)
                    break
                if all(c.poll() is not None for c in kids if c.name not in SERVICES
                       and not (hooks and hooks.excused(c))):
                    break
                if st.world_abort:
                    failure = f"run aborted by {st.world_abort}"
                    break
                if time.monotonic() - t_start > timeout_s:
                    failure = f"timeout: the run took longer than {timeout_s:g} s (tick {st.progress[0]}/{n})"
                    break
    except KeyboardInterrupt:
        failure = "interrupted (Ctrl-C)"
    try:
        rec = next(c for c in kids if c.name == RECORDER)
        if not failure:  # it leaves ~1 s after the world's stop: let it finish recording.mcap by itself
            deadline = time.monotonic() + RECORDER_WAIT_S
            while time.monotonic() < deadline and rec.poll() is None:
                st.pump(node)
        # a normal end (failure ""): everybody has usually exited already, so this returns at once
        shutdown([c for c in kids if c.name != ROUTER], lambda: node.ctl("abort", failure), lambda: st.pump(node))
        # reports published just before a child exited may still be in flight
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and len(st.reports) < sum(len(c.members or (c,)) for c in kids
                                                                     if c.name not in SERVICES):
            st.pump(node)
        router_cpu_s = _cpu_s(kids[0]) if kids[0].name == ROUTER else None  # before it exits (then /proc is gone)
        shutdown([c for c in kids if c.name == ROUTER], lambda: None, lambda: time.sleep(0.02), grace_s=0.0)
        if kids[0].name == ROUTER:
            _write_bus_json(out, run_id, endpoint, pki, ended_at=time.time())
    finally:
        node.close()
        bus.close()
        for c in kids:
            if c.log_file is not None:
                c.log_file.close()
    wall = time.monotonic() - t_start
    read_report_files(out / "reports", st, node.codec)
    rec_warning = None
    if rec.rc != 0:
        rec_warning = f"bus recorder {rec.cause()}: {out / 'recording.mcap'} may be incomplete " \
                      f"(log: {rec.log_path})"
        log.warning("%s", rec_warning)  # non-fatal: the run's status stays that of the nodes
    nodes = [c for c in kids if c.name not in SERVICES]
    if not failure:
        bad = [c for c in nodes if c.rc != 0]
        if bad:
            failure = "; ".join(f"{c.name} {c.cause()}" for c in bad)
        elif "world" not in st.reports or st.reports["world"].status != "ok":
            failure = "no successful report from the world"
    summary = build_summary(sc, opts, st.reports, [(m, c.rc, c.cause()) for c in nodes for m in c.members or (c.name,)],
                            wall, n, failure, st.lost)
    for c in nodes:
        for m in c.members or (c.name,):
            summary["processes"][m]["pid"] = c.proc.pid if c.proc else None
            if c.members:
                summary["processes"][m]["process"] = c.name
    summary["recorder"] = {"rc": rec.rc, "exit": rec.cause(), "pid": rec.proc.pid if rec.proc else None,
                           "path": str(out / "recording.mcap"), "warning": rec_warning}
    summary["run_id"] = run_id
    router = next((c for c in kids if c.name == ROUTER), None)
    summary["bus"] = {"mode": conf.bus, "endpoint": endpoint,
                      "router": None if router is None else {"rc": router.rc, "exit": router.cause(),
                                                             "cpu_s": router_cpu_s}}
    summary["security"] = security_summary(pki is not None, pki is not None, st.reports,
                                           out / "logs" / "router-acl.json" if pki and conf.acl_audit else None)
    write_run(out, summary, {}, Path(scenario_path))
    write_delays(out, st.reports)
    if failure:
        detail = f"; the world reported: {st.world_abort}" if st.world_abort and st.world_abort not in failure else ""
        lost = f"; {' '.join(st.lost)}" if st.lost else ""
        print(f"corral: zenoh run failed: {failure}{detail}{lost}. Logs: {out / 'logs'}", file=sys.stderr)
        return None
    return summary


def run_zenoh_cli(sc: Scenario, args: argparse.Namespace, env: Settings) -> dict | None:
    """Entry point for ``corral run --transport zenoh`` (see :func:`add_zenoh_arguments`)."""
    conf = conf_from_args(args, env)
    problem = check_conf(conf)
    if problem:  # a usage error: exit status 2, one line
        print(f"corral: {problem}", file=sys.stderr)
        raise SystemExit(2)
    return launch(sc, conf, args.scenario, Path(args.out), quiet=bool(args.quiet))

