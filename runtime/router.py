"""``corral router``: a Zenoh session in router mode, the hub every node of a run is a client of.

With ``--bus router`` (``corral run``'s default) the launcher starts this process
first; every node then connects to it in client mode, so a message is written once
by its Python sender and fanned out by the router (Rust), instead of once per peer
by every Python process.  It routes only: it subscribes to nothing, publishes nothing.
Stops on SIGTERM/SIGINT (exit status 0), or with its parent (``PR_SET_PDEATHSIG``).

Secure runs (``docs/security.md``): ``--pki DIR`` makes every link mutual TLS with
the router's certificate ``DIR/<cert-name>.crt`` (default ``router``); ``--acl FILE``
is the ``access_control`` section (JSON, :func:`runtime.acl.acl_config`:
deny by default, rules by certificate common name); ``--connect`` links this router
to another host's router.  ``--acl-log`` logs Zenoh's access-control decisions
(``TRACE`` of ``zenoh::net::routing::interceptor::access_control``, which Zenoh writes
to stdout) and counts
the denied messages (:class:`AclAudit`; ``--acl-count FILE`` gets the counts as JSON
when the router stops).  Zenoh 1.x exposes no counter of denials; it caches each
decision per key and client and traces one line per message
(``Using cached result: <zid> is unauthorized to Put (ingress) on <key>``), so the
router reads its own stdout through a pipe, counts those lines per client
certificate and passes every other line on to its log.  Tracing every message
has a cost (``docs/security.md``); without ``--acl-log`` nothing is traced.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import signal
import sys
import threading
from collections import Counter

from .bus import BusConf, open_session, tls_conf
from .clock import set_realtime_priority

__all__ = ["main", "router_conf", "ACL_LOG_FILTER", "AclAudit"]

log = logging.getLogger("corral.router")

#: RUST_LOG filter of --acl-log: warnings, plus every access-control decision Zenoh traces
ACL_LOG_FILTER = "warn,zenoh::net::routing::interceptor::access_control=trace"


_ANSI = re.compile(r"\x1b\[[0-9;]*m")
#: a per-message decision: "Using cached result: <zid> is unauthorized to Put (ingress) on <key>"
_DENIED = re.compile(r"Using cached result: (\w+) is unauthorized to (.+?) \((ingress|egress)\) on (\S+)")
#: a decision being cached names the client: "<zid> on Interface(lo)+CertCommonName(agent-5)+... is ..."
_SUBJECT = re.compile(r"(\w+) on \S*CertCommonName\(([^)]*)\)")


class AclAudit:
    """Counts the messages Zenoh's access control denied, from its trace lines (see the module doc)."""

    def __init__(self) -> None:
        self.cn: dict[str, str] = {}  # client zid -> certificate common name
        self.denied: Counter[tuple[str, str, str, str]] = Counter()  # (subject, action, flow, key) -> messages
        self.lock = threading.Lock()

    def feed(self, line: str) -> bool:
        """Take one log line into account; True if it is one of the ACL's trace lines."""
        if "access_control" not in line:
            return False
        line = _ANSI.sub("", line)
        m = _DENIED.search(line)
        if m:
            zid, action, flow, key = m.groups()
            with self.lock:
                self.denied[(self.cn.get(zid, zid), action, flow, key)] += 1
            return True
        m = _SUBJECT.search(line)
        if m:
            self.cn.setdefault(m.group(1), m.group(2))
        return True

    def counts(self) -> dict:
        """``denied`` (messages), ``denied_ingress``/``denied_egress`` and the first rows of the detail."""
        with self.lock:
            rows = sorted(self.denied.items(), key=lambda kv: -kv[1])
        total = sum(n for _, n in rows)
        return {"denied": total, "denied_ingress": sum(n for (_, _, f, _), n in rows if f == "ingress"),
                "denied_egress": sum(n for (_, _, f, _), n in rows if f == "egress"),
                "by_rule": [{"subject": s, "action": a, "flow": f, "key": k, "messages": n}
                            for (s, a, f, k), n in rows[:50]]}

    def tap(self, fd: int = 1) -> threading.Thread:
        """Route this process's ``fd`` (stdout: where Zenoh's tracing writes) through a pipe: ACL trace
        lines are counted, the others go on to the original file.  Call before Zenoh starts tracing."""
        sys.stdout.flush()
        self._fd = fd
        out = os.dup(fd)
        self._restore = os.dup(fd)
        r, w = os.pipe()
        os.dup2(w, fd)
        os.close(w)

        def pump() -> None:
            with os.fdopen(r, "rb", buffering=0) as src, os.fdopen(out, "wb", buffering=0) as dst:
                buf = b""
                while chunk := src.read(65536):
                    buf += chunk
                    *lines, buf = buf.split(b"\n")
                    for raw in lines:
                        if b"access_control" in raw and b"unauthorized" not in raw and b"CertCommonName(" not in raw:
                            continue  # the bulk: an allowed message (nothing to count, nothing to map)
                        if not self.feed(raw.decode("utf-8", "replace")):
                            dst.write(raw + b"\n")

        self._thread = t = threading.Thread(target=pump, name="acl-audit", daemon=True)
        t.start()
        return t

    def untap(self, timeout_s: float = 10.0) -> None:
        """Put the original file back (the pipe's last writer closes) and count what is still in the pipe."""
        sys.stdout.flush()
        os.dup2(self._restore, self._fd)
        self._thread.join(timeout_s)


def router_conf(listen: tuple[str, ...], config_file: str | None = None, connect: tuple[str, ...] = (),
                pki: str | None = None, cert_name: str = "router", acl: dict | None = None) -> BusConf:
    """The router's bus configuration (router mode, multicast scouting off; TLS and access control if given)."""
    extra: dict = {}
    if connect:  # another host's router may come up later: keep dialling
        extra.update({"connect/timeout_ms": -1, "connect/exit_on_failure": False})
    if acl is not None:
        extra["access_control"] = acl
    return BusConf(config_file=config_file, mode="router", listen=listen, connect=connect, extra=extra,
                   tls=tls_conf(pki, cert_name) if pki else None)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="corral router", description=__doc__.split("\n")[0])
    p.add_argument("--listen", action="append", required=True, help="endpoint to listen on (repeatable)")
    p.add_argument("--connect", action="append", default=[], help="another router to link to (repeatable)")
    p.add_argument("--zenoh-config", default=None, help="Zenoh JSON5 config file (see deploy/)")
    p.add_argument("--pki", default=None, metavar="DIR", help="mutual TLS with DIR/ca.crt, DIR/<cert-name>.crt/.key")
    p.add_argument("--cert-name", default="router", help="the router's certificate name (default router)")
    p.add_argument("--acl", default=None, metavar="FILE", help="access_control section (JSON) to enforce")
    p.add_argument("--acl-log", action="store_true", help="trace Zenoh's access-control decisions and count denials")
    p.add_argument("--acl-count", default=None, metavar="FILE", help="with --acl-log: write the counts (JSON) here "
                   "when the router stops")
    p.add_argument("--rt-priority", type=int, default=0, metavar="N",
                   help="SCHED_FIFO priority for the router's threads when allowed (a realtime run's --rt-priority)")
    p.add_argument("--log-level", default="INFO")
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(levelname)s router %(name)s: %(message)s")
    acl = None
    if args.acl:
        try:
            with open(args.acl, encoding="utf-8") as f:
                acl = json.load(f)
        except (OSError, ValueError) as exc:
            print(f"corral router: {args.acl}: {exc}", file=sys.stderr)
            return 2
    import zenoh

    audit = None
    if args.acl_log:
        os.environ["RUST_LOG"] = ACL_LOG_FILTER
        os.environ["NO_COLOR"] = "1"  # plain lines: less to write and to parse
        audit = AclAudit()
        audit.tap(1)  # Zenoh's tracing writes to stdout
    if args.acl_log or "RUST_LOG" in os.environ:
        zenoh.init_log_from_env_or("warn")
    done = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda signum, _frame: done.set())
    conf = router_conf(tuple(args.listen), args.zenoh_config, tuple(args.connect), args.pki, args.cert_name, acl)
    session = open_session(conf)
    if args.rt_priority > 0:  # every message of the run passes here: it must not wait behind the nodes' loops
        set_realtime_priority(args.rt_priority)
    log.info("router %s listening on %s%s%s", session.zid(), ", ".join(args.listen),
             f", linked to {', '.join(args.connect)}" if args.connect else "",
             f"; mutual TLS ({args.pki}/{args.cert_name}.crt)" if args.pki else "")
    if acl is not None:
        log.info("access control: default %s, %d rules, %d subjects", acl.get("default_permission"),
                 len(acl.get("rules", [])), len(acl.get("subjects", [])))
    try:
        done.wait()
    finally:
        session.close()
        if audit is not None:
            audit.untap()
            counts = audit.counts()
            log.info("access control denied %d messages (%d ingress, %d egress)", counts["denied"],
                     counts["denied_ingress"], counts["denied_egress"])
            if args.acl_count:
                with open(args.acl_count + ".tmp", "w", encoding="utf-8") as f:
                    json.dump(counts, f, indent=1)
                os.replace(args.acl_count + ".tmp", args.acl_count)
    log.info("router: stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
