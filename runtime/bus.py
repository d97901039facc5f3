"""How a process joins the bus: the :class:`Bus` interface, its Zenoh implementation, the config.

Every corral node talks to the bus through :class:`Bus` -- publish bytes on a key,
subscribe to a key expression, declare and watch liveliness tokens -- so that the
loops above it take a bus as an argument: :class:`ZenohBus` in a process,
:class:`runtime.memory.MemoryHub` in unit tests.

On one host the launcher runs every process in **peer mode** on 127.0.0.1 with
explicit endpoints and multicast scouting off: the world listens on a port chosen by
the launcher, every other process listens on an ephemeral loopback port and connects
to the world; gossip scouting (over the established links) lets the peers find each
other and form a full mesh, so nothing has to be installed or started by hand.  For
several hosts, pass a Zenoh config file (``deploy/client.json5`` with a router, see
``deploy/README.md``).

With :class:`TlsConf` (``--pki DIR --cert-name NAME``) every link is mutual TLS
(Zenoh's ``transport/link/tls``, ``enable_mtls``; plain TCP is not accepted): the
process presents ``DIR/NAME.crt`` and trusts only certificates signed by
``DIR/ca.crt``; a client checks that the router's certificate names the address it
connects to (``verify_name_on_connect``).  See ``docs/security.md``.
"""

from __future__ import annotations

import argparse
import json
import logging
import socket
import sys
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import zenoh

__all__ = ["Bus", "Declared", "ZenohBus", "BusConf", "TlsConf", "tls_conf", "make_config", "open_session", "open_bus",
           "free_port", "add_bus_arguments", "bus_conf_from_args"]

log = logging.getLogger("corral.bus")


@dataclass(frozen=True)
class TlsConf:
    """Mutual TLS: the CA every peer's certificate must be signed by, this process's certificate and key."""

    ca: str
    cert: str
    key: str
    verify_name: bool = True  # a client checks the router certificate's names against the address it dials


def tls_conf(pki_dir: str, name: str) -> TlsConf:
    """The files of process ``name`` in a PKI directory (``ca.crt``, ``<name>.crt``, ``<name>.key``)."""
    return TlsConf(f"{pki_dir}/ca.crt", f"{pki_dir}/{name}.crt", f"{pki_dir}/{name}.key")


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
    tls : TlsConf, optional
        Mutual TLS on every link (endpoints ``tls/host:port``).
    extra : dict
        Further config keys (e.g. ``access_control`` of a router), inserted last.
    """

    config_file: str | None = None
    mode: str = "peer"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)
    connect: tuple[str, ...] = ()
    multicast: bool = False
    extra: dict[str, Any] = field(default_factory=dict)
    tls: TlsConf | None = None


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
    if conf.tls is not None:
        t = conf.tls
        tls = {"root_ca_certificate": t.ca, "enable_mtls": True, "verify_name_on_connect": t.verify_name,
               # a router also dials other routers (several hosts): it presents the same certificate
               "connect_certificate": t.cert, "connect_private_key": t.key}
        if conf.mode == "router" or conf.listen:
            tls.update(listen_certificate=t.cert, listen_private_key=t.key)
        cfg.insert_json5("transport/link/tls", json.dumps(tls))
        cfg.insert_json5("transport/link/protocols", json.dumps(["tls"]))  # no plain TCP link, in or out
    for key, value in conf.extra.items():
        cfg.insert_json5(key, json.dumps(value))
    return cfg


def open_session(conf: BusConf) -> zenoh.Session:
    """Open a Zenoh session for ``conf`` (logs the endpoints)."""
    session = zenoh.open(make_config(conf))
    log.info("zenoh session %s mode=%s listen=%s connect=%s", session.zid(), conf.mode, conf.listen, conf.connect)
    return session


class Declared(Protocol):
    """Something declared on the bus (a subscriber, a liveliness token) that can be undeclared."""

    def undeclare(self) -> None: ...


class Polled(Protocol):
    """A subscription read by polling (see :meth:`Bus.subscribe_polled`)."""

    def try_recv(self) -> tuple[str, bytes] | None:
        """The oldest sample held, as (key, payload), or None if there is none."""
        ...

    def undeclare(self) -> None: ...


class Bus(Protocol):
    """What a node needs of the bus.

    Callbacks may run on the bus's own threads: they must only hand the sample over
    (:class:`runtime.inbound.Inbound` enqueues it for the node's loop).
    """

    @property
    def ident(self) -> str:
        """This participant's id on the bus (logged)."""
        ...

    def publisher(self, key: str, drop: bool = False) -> Callable[[bytes], None]:
        """A function that puts bytes on ``key`` (reliable; blocks rather than drops, unless ``drop``:
        then a put that finds the way congested is dropped -- for the periodic streams of a realtime run)."""
        ...

    def subscribe(self, key: str, callback: Callable[[str, bytes], None]) -> Declared:
        """Call ``callback(key, payload)`` for every sample on the key expression ``key``."""
        ...

    def subscribe_polled(self, key: str, capacity: int) -> Polled:
        """Samples on ``key`` kept in a ring of ``capacity`` (the oldest dropped when full), read by
        :meth:`Polled.try_recv` on the node's own thread: no callback, no thread wake-up per sample."""
        ...

    def declare_token(self, key: str) -> Declared:
        """A liveliness token on ``key``: present until undeclared or the participant leaves."""
        ...

    def watch_tokens(self, key: str, callback: Callable[[str, bool], None]) -> Declared:
        """Call ``callback(key, alive)`` for every token on ``key`` (those present first, then changes)."""
        ...

    def close(self) -> None: ...


class ZenohBus:
    """:class:`Bus` over a Zenoh session; a context manager that closes the session.

    Parameters
    ----------
    session : zenoh.Session
        An open session (see :func:`open_session`).
    indirect : bool
        Run the Python callbacks on Zenoh's hand-off thread rather than on its rx threads
        (``CORRAL_INDIRECT``; not measurably slower, and a GIL holder waiting on Zenoh
        cannot deadlock).
    """

    def __init__(self, session: zenoh.Session, indirect: bool = True) -> None:
        self.session = session
        self.indirect = indirect

    @property
    def ident(self) -> str:
        return str(self.session.zid())

    def publisher(self, key: str, drop: bool = False) -> Callable[[bytes], None]:
        cc = zenoh.CongestionControl.DROP if drop else zenoh.CongestionControl.BLOCK
        pub = self.session.declare_publisher(
            key, congestion_control=cc, reliability=zenoh.Reliability.RELIABLE,
            express=True,
        )
        return pub.put

    def subscribe(self, key: str, callback: Callable[[str, bytes], None]) -> Declared:
        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.payload.to_bytes())

        return self.session.declare_subscriber(key, zenoh.handlers.Callback(on_sample, indirect=self.indirect))

    def subscribe_polled(self, key: str, capacity: int) -> Polled:
        # a RingChannel, not a FifoChannel: a full FIFO blocks Zenoh's rx thread (and with it every
        # subscription of the session) until the node reads; a stopped node must not stall the bus
        return _ZenohPolled(self.session.declare_subscriber(key, zenoh.handlers.RingChannel(capacity)))

    def declare_token(self, key: str) -> Declared:
        return self.session.liveliness().declare_token(key)

    def watch_tokens(self, key: str, callback: Callable[[str, bool], None]) -> Declared:
        def on_token(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        return self.session.liveliness().declare_subscriber(key, on_token, history=True)

    def close(self) -> None:
        # closing the session undeclares everything declared on it (publishers, tokens, subscribers)
        self.session.close()

    def __enter__(self) -> ZenohBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _ZenohPolled:
    """A Zenoh subscriber on a ring channel, as :class:`Polled`."""

    def __init__(self, sub: zenoh.Subscriber) -> None:
        self._sub = sub

    def try_recv(self) -> tuple[str, bytes] | None:
        sample = self._sub.try_recv()
        if sample is None:
            return None
        return str(sample.key_expr), sample.payload.to_bytes()

    def undeclare(self) -> None:
        self._sub.undeclare()


def open_bus(conf: BusConf, indirect: bool = True) -> ZenohBus:
    """Open a Zenoh session for ``conf`` as a :class:`ZenohBus` (use it in a ``with`` block)."""
    return ZenohBus(open_session(conf), indirect)


def add_bus_arguments(p: argparse.ArgumentParser) -> None:
    """--zenoh-config, --mode, --listen, --connect."""
    g = p.add_argument_group("bus (Zenoh)")
    g.add_argument("--zenoh-config", default=None, help="Zenoh JSON5 config file (see deploy/)")
    g.add_argument("--mode", choices=["peer", "client", "router"], default="peer")
    g.add_argument("--listen", action="append", default=None, help="endpoint to listen on (repeatable)")
    g.add_argument("--connect", action="append", default=None, help="endpoint to connect to (repeatable)")
    g.add_argument("--multicast", action="store_true", help="enable multicast scouting (off by default)")
    g.add_argument("--pki", default=None, metavar="DIR",
                   help="mutual TLS: DIR/ca.crt and this process's DIR/<cert-name>.crt/.key (endpoints tls/...)")
    g.add_argument("--cert-name", default=None, help="with --pki: the certificate's name (agent-3, world, ...)")


def _is_loopback(endpoint: str) -> bool:
    """Whether a Zenoh endpoint such as ``tcp/127.0.0.1:7447`` or ``tcp/[::1]:7447`` is on loopback."""
    addr = endpoint.split("/", 1)[-1].split("#", 1)[0]
    host = addr[1:addr.index("]")] if addr.startswith("[") else addr.rsplit(":", 1)[0]
    return host in ("localhost", "::1") or host.startswith("127.")


def default_listen(connect: tuple[str, ...]) -> tuple[str, ...]:
    """Where a peer listens when ``--listen`` is not given.

    Peers learn each other's locators by gossip: a node that connects to another
    host but listens on loopback advertises an address nobody else can reach (the
    agents of one host would never connect to the leaders of another).  So a peer
    that connects off-host listens on every interface; one that stays on loopback
    keeps to 127.0.0.1.
    """
    if any(not _is_loopback(ep) for ep in connect):
        return ("tcp/0.0.0.0:0",)
    return ("tcp/127.0.0.1:0",)


def bus_conf_from_args(args: argparse.Namespace) -> BusConf:
    connect = tuple(args.connect or ())
    if args.listen:
        listen = tuple(args.listen)
    elif args.zenoh_config or args.mode == "client":
        listen = ()
    else:
        listen = default_listen(connect)
    tls = None
    if getattr(args, "pki", None):
        if not args.cert_name:
            print("corral: --pki needs --cert-name (the process's certificate, e.g. agent-3)", file=sys.stderr)
            raise SystemExit(2)
        tls = tls_conf(args.pki, args.cert_name)
    return BusConf(args.zenoh_config, args.mode, listen, connect, args.multicast, tls=tls)
