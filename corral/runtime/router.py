"""``corral router``: a Zenoh session in router mode, the hub every node of a run is a client of.

With ``--bus router`` (``corral run``'s default) the launcher starts this process
first; every node then connects to it in client mode, so a message is written once
by its Python sender and fanned out by the router (Rust), instead of once per peer
by every Python process.  It routes only: it subscribes to nothing, publishes nothing.
Stops on SIGTERM/SIGINT (exit status 0), or with its parent (``PR_SET_PDEATHSIG``).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading

from .bus import BusConf, open_session

__all__ = ["main", "router_conf"]

log = logging.getLogger("corral.router")


def router_conf(listen: tuple[str, ...], config_file: str | None = None) -> BusConf:
    """The router's bus configuration (router mode, multicast scouting off)."""
    return BusConf(config_file=config_file, mode="router", listen=listen)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="corral router", description=__doc__.split("\n")[0])
    p.add_argument("--listen", action="append", required=True, help="endpoint to listen on (repeatable)")
    p.add_argument("--zenoh-config", default=None, help="Zenoh JSON5 config file (TLS, ACL; see deploy/)")
    p.add_argument("--log-level", default="INFO")
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(levelname)s router %(name)s: %(message)s")
    done = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda signum, _frame: done.set())
    session = open_session(router_conf(tuple(args.listen), args.zenoh_config))
    log.info("router %s listening on %s", session.zid(), ", ".join(args.listen))
    try:
        done.wait()
    finally:
        session.close()
    log.info("router: stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
