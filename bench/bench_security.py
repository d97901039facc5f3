"""What the secure bus costs: mutual TLS and the router's access control, per message and per run.

1. round trips: two client sessions of one router (all in this process, 127.0.0.1):
   ``ping`` puts a payload, ``pong`` echoes it, ``ping`` waits for the echo; min / median /
   p99 of the round trip (two puts, four link crossings, two router hops) for a command-sized
   and a tick-sized payload, over plain TCP, mutual TLS, and mutual TLS with access control
   (deny by default, rules by certificate name) -- and the ratio to TCP;
2. runs (``--run-duration``): ``corral run`` lockstep, plain vs ``--secure --no-acl-audit`` vs
   ``--secure``: wall time, the world's loop time and tick time (min / median / p99), digests;
3. realtime (``--realtime-duration``, the scenario's 50 Hz, speed 1): plain vs ``--secure``,
   deadline misses and loop jitter p99 (median and max over the processes).

Usage::

    python bench/bench_security.py                          # round trips only
    python bench/bench_security.py --run-duration 10 --realtime-duration 20
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import zenoh  # noqa: E402

from corral.launcher import LaunchConf, launch  # noqa: E402
from corral.pki import ensure_pki  # noqa: E402
from runtime.bus import BusConf, free_port, make_config, open_session, tls_conf  # noqa: E402
from runtime.conf import RunOptions  # noqa: E402
from runtime.router import router_conf  # noqa: E402
from wire.overrides import with_overrides  # noqa: E402
from wire.scenario import load_scenario  # noqa: E402

PAPER = ROOT / "scenarios" / "paper.toml"
PAYLOADS = {"cmd (~200 B)": 200, "tick (~1.6 kB)": 1600}
MODES = ("tcp", "tls", "tls+acl")
ROUNDS = 10


def _q(values: list[float]) -> tuple[float, float, float]:
    a = np.asarray(values, dtype=float)
    return float(a.min()), float(np.median(a)), float(np.percentile(a, 99))


def _bench_acl() -> dict:
    rule = lambda rid, msgs, flows, keys: {"id": rid, "messages": msgs, "flows": flows,  # noqa: E731
                                           "permission": "allow", "key_exprs": keys}
    return {"enabled": True, "default_permission": "deny",
            "rules": [rule("disc", ["declare_subscriber"], ["egress"], ["bench/**"]),
                      rule("ping-out", ["put"], ["ingress"], ["bench/ping"]),
                      rule("ping-in", ["put"], ["egress"], ["bench/pong"]),
                      rule("ping-sub", ["declare_subscriber"], ["ingress"], ["bench/pong"]),
                      rule("pong-out", ["put"], ["ingress"], ["bench/pong"]),
                      rule("pong-in", ["put"], ["egress"], ["bench/ping"]),
                      rule("pong-sub", ["declare_subscriber"], ["ingress"], ["bench/ping"])],
            "subjects": [{"id": "ping", "cert_common_names": ["world"]}, {"id": "pong", "cert_common_names": ["agent-1"]}],
            "policies": [{"rules": ["disc", "ping-out", "ping-in", "ping-sub"], "subjects": ["ping"]},
                         {"rules": ["disc", "pong-out", "pong-in", "pong-sub"], "subjects": ["pong"]}]}


def round_trips(mode: str, pki_dir: Path, n: int, size: int) -> tuple[list[float], float]:
    """``n`` ping-pong round trips (µs) through a router in ``mode`` (tcp, tls, tls+acl), and the CPU time
    this process (router and both clients: every encryption and decryption of the round trip) spent on them."""
    secure = mode != "tcp"
    ep = f"{'tls' if secure else 'tcp'}/127.0.0.1:{free_port()}"
    router = open_session(router_conf((ep,), pki=str(pki_dir) if secure else None,
                                      acl=_bench_acl() if mode == "tls+acl" else None))
    sessions = []
    try:
        for name in ("world", "agent-1"):
            conf = BusConf(mode="client", listen=(), connect=(ep,), tls=tls_conf(str(pki_dir), name) if secure else None)
            sessions.append(zenoh.open(make_config(conf)))
        ping, pong = sessions
        pub_pong = pong.declare_publisher("bench/pong", congestion_control=zenoh.CongestionControl.BLOCK, express=True)
        pong.declare_subscriber("bench/ping", lambda s: pub_pong.put(s.payload.to_bytes()))
        got = threading.Event()
        ping.declare_subscriber("bench/pong", lambda s: got.set())
        pub = ping.declare_publisher("bench/ping", congestion_control=zenoh.CongestionControl.BLOCK, express=True)
        payload = bytes(size)
        deadline = time.monotonic() + 10.0
        while not got.wait(0.05):  # routing settled: one echo came back
            assert time.monotonic() < deadline, f"{mode}: no echo within 10 s"
            pub.put(payload)
        out = []
        cpu0 = time.process_time()
        for _ in range(n):
            got.clear()
            t0 = time.perf_counter_ns()
            pub.put(payload)
            if not got.wait(2.0):
                raise RuntimeError(f"{mode}: an echo took longer than 2 s")
            out.append((time.perf_counter_ns() - t0) / 1e3)
        return out, time.process_time() - cpu0
    finally:
        for s in sessions:
            s.close()
        router.close()


VARIANTS = {"plain": (False, False), "secure, no audit": (True, False), "secure": (True, True)}


def _run(duration: float, variant: str, clock: str, out: Path) -> dict:
    sc = with_overrides(load_scenario(PAPER), duration_s=duration)
    secure, audit = VARIANTS[variant]
    conf = LaunchConf(options=RunOptions(clock=clock), secure=secure, acl_audit=audit)
    s = launch(sc, conf, str(PAPER), out, quiet=True)
    if s is None:
        raise RuntimeError(f"run failed ({variant}, {clock}); logs in {out / 'logs'}")
    return s


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--n", type=int, default=2000, help="round trips per mode and payload")
    p.add_argument("--run-duration", type=float, default=0.0, help="simulated s of the lockstep runs (0: skip)")
    p.add_argument("--realtime-duration", type=float, default=0.0, help="simulated s of the realtime runs (0: skip)")
    p.add_argument("--repeat", type=int, default=1, help="runs per variant (interleaved)")
    p.add_argument("--json", default=None, help="also write the figures here")
    p.add_argument("--keep", default=None, metavar="DIR", help="keep the run directories (and PKI) in DIR")
    args = p.parse_args()
    con = Console()
    res: dict = {"round_trip_us": {}}
    with tempfile.TemporaryDirectory() as scratch:
        tmp = args.keep or scratch
        pki = ensure_pki(Path(tmp) / "pki", ["world", "agent-1", "router"])
        t = Table(title=f"put -> echo round trip through one router, {args.n} each (µs)")
        for col in ("payload", "link", "min", "median", "p99", "median / tcp", "p99 / tcp", "CPU µs / round trip"):
            t.add_column(col, justify="right")
        for label, size in PAYLOADS.items() if args.n > 0 else ():
            base = None
            samples: dict[str, list[float]] = {m: [] for m in MODES}
            cpu: dict[str, float] = {m: 0.0 for m in MODES}
            for _ in range(ROUNDS):  # interleaved: a change of the machine's load hits every mode alike
                for mode in MODES:
                    rtt, cpu_s = round_trips(mode, pki.dir, args.n // ROUNDS, size)
                    samples[mode] += rtt
                    cpu[mode] += cpu_s
            for mode in MODES:
                q = _q(samples[mode])
                cpu_us = cpu[mode] / len(samples[mode]) * 1e6
                base = base or q
                res["round_trip_us"][f"{label} {mode}"] = {"min_median_p99": q, "cpu_us": cpu_us}
                t.add_row(label, mode, f"{q[0]:.0f}", f"{q[1]:.0f}", f"{q[2]:.0f}", f"{q[1] / base[1]:.2f}",
                          f"{q[2] / base[2]:.2f}", f"{cpu_us:.0f}")
        if args.n > 0:
            con.print(t)
        for clock, dur in (("lockstep", args.run_duration), ("realtime", args.realtime_duration)):
            if dur <= 0:
                continue
            t = Table(title=f"paper scenario, {dur:g} s simulated, {clock}")
            for col in ("bus", "wall s", "world loop s", "router CPU s", "tick min/med/p99 µs", "deadline misses",
                        "jitter p99 median/max µs", "denied", "digest"):
                t.add_column(col, justify="right")
            for rep, variant in [(r, v) for r in range(args.repeat) for v in VARIANTS]:
                tag = f"{clock}-{variant.replace(' ', '').replace(',', '-')}-{rep}"
                s = _run(dur, variant, clock, Path(tmp) / tag)
                w = s["processes"]["world"]["stats"]
                jit = s["loop_jitter_us"]
                res[f"{clock} {variant} #{rep}"] = {
                    "wall_s": s["wall_s"], "loop_wall_s": w.get("loop_wall_s"), "tick_us": [w.get("tick_min_us"),
                    w.get("tick_p50_us"), w.get("tick_p99_us")], "deadline_misses": s["deadline_misses"],
                    "jitter_p99": jit, "digest": s["digest"], "security": s["security"],
                    "router_cpu_s": (s["bus"]["router"] or {}).get("cpu_s")}
                t.add_row(variant, f"{s['wall_s']:.1f}", f"{w.get('loop_wall_s', 0):.2f}",
                          f"{(s['bus']['router'] or {}).get('cpu_s') or 0:.2f}",
                          f"{w.get('tick_min_us', 0):.0f}/{w.get('tick_p50_us', 0):.0f}/{w.get('tick_p99_us', 0):.0f}",
                          str(s["deadline_misses"]),
                          f"{jit['p99_median'] or 0:.0f}/{jit['p99_max'] or 0:.0f}",
                          str(s["security"]["denied_by_rule"]), str(s["digest"])[:12])
            con.print(t)
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
