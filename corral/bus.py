"""Zenoh session helpers: configuration, opening, a merged inbound queue.

Every corral process opens one Zenoh session.  On one host the launcher runs
them all in **peer mode** on 127.0.0.1 with explicit endpoints and multicast
scouting off: the world listens on a port chosen by the launcher, every other
process listens on an ephemeral loopback port and connects to the world; gossip
scouting (over the established links) lets the peers find each other and form a
full mesh, so nothing has to be installed or started by hand.  For several hosts,
pass a Zenoh config file (``deploy/client.json5`` with a router, see
``deploy/README.md``).
"""

from __future__ import annotations

import argparse
import collections
import json
import logging
import queue
import os
import signal
import socket
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Callable

import zenoh

from wire.codec import MAX_PAYLOAD_BYTES, Codec, encode
from wire.keys import Keys
from wire.messages import CtlMsg, Header, Message

__all__ = [
    "BusConf", "make_config", "open_session", "free_port", "Inbound", "add_bus_arguments", "bus_conf_from_args",
    "Node", "Stop", "install_signal_handlers", "NodeConf", "add_node_arguments", "node_conf_from_args", "node_args",
    "load_node_scenario", "setup_logging", "profiled",
]

log = logging.getLogger("corral.bus")

#: GIL switch interval of node processes (default 5 ms would delay every callback hand-off)
SWITCH_INTERVAL_S = float(os.environ.get("CORRAL_SWITCH_INTERVAL_S", "0.0002"))
#: zenoh's hand-off thread between its rx threads and the Python callbacks (CORRAL_INDIRECT=0: call the
#: callbacks on the rx threads; not measurably faster here, and a GIL holder waiting on zenoh could deadlock)
INDIRECT = os.environ.get("CORRAL_INDIRECT", "1") == "1"
#: quiet subscriptions (no wake-up per neighbour state; CORRAL_QUIET=0 to wake on every sample)
QUIET = os.environ.get("CORRAL_QUIET", "1") == "1"


@dataclass(frozen=True)
class BusConf:
    """How a process joins the bus.

    Attributes
    ----------
    config_file : str | None
        A Zenoh JSON5 config file; when given, ``listen``/``connect`` are added to it.
    mode : str
        ``peer`` (default), ``client`` or ``router``.
    listen, connect : tuple of str
        Zenoh endpoints such as ``tcp/127.0.0.1:7447``.
    multicast : bool
        Multicast scouting (off by default: loopback runs use explicit endpoints).
    """

    config_file: str | None = None
    mode: str = "peer"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)
    connect: tuple[str, ...] = ()
    multicast: bool = False
    extra: dict[str, Any] = field(default_factory=dict)


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free a moment ago (the launcher picks the world's port with it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def make_config(conf: BusConf) -> zenoh.Config:
    """The :class:`zenoh.Config` for ``conf``."""
    cfg = zenoh.Config.from_file(conf.config_file) if conf.config_file else zenoh.Config()
    if not conf.config_file or conf.mode != "peer":
        cfg.insert_json5("mode", json.dumps(conf.mode))
    if conf.listen:
        cfg.insert_json5("listen/endpoints", json.dumps(list(conf.listen)))
    if conf.connect:
        cfg.insert_json5("connect/endpoints", json.dumps(list(conf.connect)))
    if not conf.config_file:
        cfg.insert_json5("scouting/multicast/enabled", json.dumps(conf.multicast))
        # keep retrying the world's endpoint while it starts
        cfg.insert_json5("connect/timeout_ms", "-1")
        cfg.insert_json5("connect/exit_on_failure", "false")
        # the world may start listening a moment after the others: retry fast, not with 1-4 s back-off
        cfg.insert_json5("connect/retry", '{"period_init_ms": 50, "period_max_ms": 500, "period_increase_factor": 1.5}')
    for key, value in conf.extra.items():
        cfg.insert_json5(key, json.dumps(value))
    return cfg


def open_session(conf: BusConf) -> zenoh.Session:
    """Open a Zenoh session for ``conf`` (logs the endpoints)."""
    session = zenoh.open(make_config(conf))
    log.info("zenoh session %s mode=%s listen=%s connect=%s", session.zid(), conf.mode, conf.listen, conf.connect)
    return session


class Inbound:
    """All subscriptions of a node merged into one thread-safe queue.

    Zenoh calls the subscriber callbacks on its own threads; each callback only
    appends ``(tag, key, payload bytes)`` to the queue, the node's main loop does
    the decoding and all the work.
    """

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self.q: queue.SimpleQueue[tuple[str, str, bytes] | None] = queue.SimpleQueue()
        self._quiet: collections.deque[tuple[str, str, bytes]] = collections.deque()
        #: set while the main loop waits for quiet samples: then they wake it too
        self.want_quiet = False
        self._subs: list[Any] = []

    def subscribe(self, key: str, tag: str, wake: bool = True) -> None:
        """Queue every sample on ``key`` (may contain wildcards) under ``tag``.

        ``wake=False``: the sample is kept without waking the main loop (unless it set
        :attr:`want_quiet`); it is returned by the next :meth:`get` -- for inputs that are
        normally there before they are needed (neighbour states in lockstep), this saves a
        thread wake-up per message.
        """
        put = self.q.put
        if not wake and QUIET:
            quiet = self._quiet

            def on_quiet(sample: zenoh.Sample) -> None:
                quiet.append((tag, str(sample.key_expr), sample.payload.to_bytes()))
                if self.want_quiet:
                    put(None)  # wake the waiting loop

            self._subs.append(self.session.declare_subscriber(key, zenoh.handlers.Callback(on_quiet, indirect=INDIRECT)))
            return

        def on_sample(sample: zenoh.Sample) -> None:
            put((tag, str(sample.key_expr), sample.payload.to_bytes()))

        self._subs.append(self.session.declare_subscriber(key, zenoh.handlers.Callback(on_sample, indirect=INDIRECT)))

    def liveliness(self, key: str, tag: str) -> None:
        """Queue liveliness put/delete events on ``key`` (``payload`` is b"+" or b"-")."""
        put = self.q.put

        def on_token(sample: zenoh.Sample) -> None:
            alive = sample.kind == zenoh.SampleKind.PUT
            put((tag, str(sample.key_expr), b"+" if alive else b"-"))

        self._subs.append(self.session.liveliness().declare_subscriber(key, on_token, history=True))

    def get(self, timeout_s: float | None) -> tuple[str, str, bytes] | None:
        """Next sample (quiet ones first), or None after ``timeout_s`` (or on a wake-up marker)."""
        if self._quiet:
            return self._quiet.popleft()
        try:
            item = self.q.get(timeout=timeout_s) if timeout_s is None or timeout_s > 0 else self.q.get_nowait()
        except queue.Empty:
            return None
        if item is None:
            return self._quiet.popleft() if self._quiet else None
        return item

    def close(self) -> None:
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception:  # session may already be closed
                pass
        self._subs.clear()


def add_bus_arguments(p: argparse.ArgumentParser) -> None:
    """--zenoh-config, --mode, --listen, --connect."""
    g = p.add_argument_group("bus (Zenoh)")
    g.add_argument("--zenoh-config", default=None, help="Zenoh JSON5 config file (see deploy/)")
    g.add_argument("--mode", choices=["peer", "client", "router"], default="peer")
    g.add_argument("--listen", action="append", default=None, help="endpoint to listen on (repeatable)")
    g.add_argument("--connect", action="append", default=None, help="endpoint to connect to (repeatable)")
    g.add_argument("--multicast", action="store_true", help="enable multicast scouting (off by default)")


def bus_conf_from_args(args: argparse.Namespace) -> BusConf:
    listen = tuple(args.listen) if args.listen else (() if args.zenoh_config or args.mode == "client" else ("tcp/127.0.0.1:0",))
    return BusConf(args.zenoh_config, args.mode, listen, tuple(args.connect or ()), args.multicast)


class Stop(Exception):
    """Leave the node's loop: ``code`` is the exit status, ``reason`` one line."""

    def __init__(self, reason: str, code: int = 0) -> None:
        super().__init__(reason)
        self.reason = reason
        self.code = code


def install_signal_handlers() -> None:
    """SIGTERM/SIGINT raise :class:`Stop` in the main thread (clean shutdown, exit 0)."""

    def handler(signum: int, _frame: object) -> None:
        raise Stop(f"stopped by {signal.Signals(signum).name}", 0)

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


class Node:
    """What every corral process has: a session, the run's keys, a codec, an inbound queue.

    Parameters
    ----------
    proc : str
        Process name (``world``, ``leaders``, ``agent-3``, ``launcher``).
    run_id : str
        The run's key prefix chunk.
    bus : BusConf
        How to join the bus.
    max_bytes : int
        Inbound payload size limit of the codec.
    """

    def __init__(self, proc: str, run_id: str, bus: BusConf, max_bytes: int = MAX_PAYLOAD_BYTES,
                 report_dir: str | None = None) -> None:
        self.proc = proc
        self.report_dir = report_dir
        self.keys = Keys(run_id)
        self.session = open_session(bus)
        self.codec = Codec(max_bytes)
        self.inbound = Inbound(self.session)
        self.incarnation = (os.getpid() << 16) ^ (time.time_ns() & 0xFFFF)
        sys.setswitchinterval(SWITCH_INTERVAL_S)  # zenoh callback threads must get the GIL quickly
        self.published: Counter[str] = Counter()
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._token: zenoh.LivelinessToken | None = None
        self.declare(self.keys.report(proc))

    def hdr(self, seq: int) -> Header:
        return Header(self.proc, self.incarnation, seq, time.time())

    def declare(self, key: str) -> zenoh.Publisher:
        """The publisher of ``key`` (reliable, blocking congestion control: nothing is dropped).

        Nodes declare their publishers before the handshake, so routing is settled by tick 0.
        """
        pub = self._pubs.get(key)
        if pub is None:
            pub = self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE,
                express=True,
            )
            self._pubs[key] = pub
        return pub

    def put(self, key: str, msg: Message) -> None:
        """Publish ``msg`` on ``key``."""
        pub = self._pubs.get(key) or self.declare(key)
        pub.put(encode(msg))
        self.published[type(msg).__name__] += 1

    def report(self, msg: Message) -> None:
        """Publish the end-of-run report, and write it to ``report_dir/<proc>.msgpack`` when set
        (the launcher reads the file if the bus copy did not arrive before the process exited)."""
        data = encode(msg)
        if self.report_dir:
            path = os.path.join(self.report_dir, f"{self.proc}.msgpack")
            with open(path + ".tmp", "wb") as f:
                f.write(data)
            os.replace(path + ".tmp", path)
        self.declare(self.keys.report(self.proc)).put(data)

    def ctl(self, what: str, reason: str = "", t0_wall: float = 0.0, value: int = 0, seq: int = 0) -> None:
        self.put(self.keys.ctl(self.proc), CtlMsg(self.hdr(seq), what, reason, t0_wall, value))  # type: ignore[arg-type]

    def wait_start(self, handle: Callable[[str, str, bytes], None], ready: Callable[[], bool],
                   probe: Callable[[], None] | None, timeout_s: float,
                   reply: Callable[[], None] | None = None) -> CtlMsg:
        """Answer the world's pings until it sends ``start``; other traffic goes to ``handle``.

        ``ready()`` says whether this node has heard everything it needs (e.g. a probe
        from each in-neighbour); ``probe()`` is called every 20 ms so that others can
        check their paths to this node.  Raises :class:`Stop` on abort/stop or timeout.
        """
        deadline = time.monotonic() + timeout_s
        next_probe = 0.0
        while True:
            now = time.monotonic()
            if now > deadline:
                raise Stop(f"{self.proc}: no start from the world within {timeout_s:g} s", 1)
            if probe is not None and now >= next_probe:
                probe()
                next_probe = now + 0.02
            item = self.inbound.get(0.02)
            if item is None:
                continue
            tag, key, data = item
            if tag != "ctl":
                handle(tag, key, data)
                continue
            msg = self.codec.decode(data, CtlMsg, key)
            if msg is None:
                continue
            if msg.what == "ping" and ready():
                (reply or (lambda: self.ctl("ready")))()
            elif msg.what == "start":
                return msg
            elif msg.what in ("stop", "abort"):
                raise Stop(f"{msg.what} from {msg.hdr.sender} before start: {msg.reason}", 0)

    def declare_alive(self) -> None:
        """Declare the liveliness token ``corral/<run>/alive/<proc>`` (after the subscriptions)."""
        self._token = self.session.liveliness().declare_token(self.keys.alive(self.proc))

    def close(self) -> None:
        self.inbound.close()
        for pub in self._pubs.values():
            try:
                pub.undeclare()
            except Exception:
                pass
        if self._token is not None:
            try:
                self._token.undeclare()
            except Exception:
                pass
        try:
            self.session.close()
        except Exception:
            pass


# -- what every node's command line shares ---------------------------------------------------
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
