"""The bus's own floor: the run's message pattern over corral's Zenoh setup, with no corral work.

    python bench/bench_bus_floor.py [--duration 60] [--rate 50] [--scenario scenarios/paper.toml | --followers N]
                                    [--clock realtime|lockstep] [--recorder/--no-recorder] [--json FILE]

One process per follower, a world, a leaders process, a bus recorder and the router, as
``corral run`` starts them (the same router command, the same client sessions, publishers and
polled subscriptions of :mod:`runtime.bus`, the same Zenoh runtime sizes), exchanging the
scenario's messages at the control rate: the world puts a tick message (the size of a
``TickMsg`` of this swarm) at ``t0 + k P``; the leaders put one state each; every follower, in
its slot of the period (as ``--agent-phase spread``), takes what its polled subscriptions hold
(the tick and its in-neighbours' states, the scenario's graph), decodes each payload with
msgspec, and puts a state and a command of the real sizes; the world drains the commands; the
recorder drains everything every 20 ms.  No controller, no plant, no delay line, no validation.

``--clock lockstep``: no clock; the world puts tick k once it holds every follower's command
of tick k - 1, and each follower, woken by a callback as corral's lockstep loop is, puts its
state on tick k, waits for its in-neighbours' states of tick k - 1, and puts its command.  The
loop wall per tick is then the floor of corral's lockstep wall per tick; the table compares it
with the in-process run of the same scenario and duration, timed in this process (the
baseline the issue's ratio is taken against).

What each process uses of the CPU here is what the same process of a corral run cannot go
below on this machine with this bus: the difference is corral's own work (control law,
netem, codec checks, reports).  Prints CPU per tick per process kind, the whole swarm's
cores, and the followers' slot lateness (p50/p99/max) and periods missed.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import msgspec
import numpy as np
from rich.console import Console
from rich.table import Table

from corral.launcher import NODE_ZENOH_RUNTIME
from runtime.bus import BusConf, free_port, open_bus
from runtime.clock import pause_gc
from wire.scenario import load_scenario

STATE_BYTES, CMD_BYTES = 120, 230  # a StateMsg and a CmdMsg of the paper run (recording.mcap)
TICK_BYTES_PER_AGENT = 73  # a paper TickMsg is ~1019 B for 14 agents and 4 obstacles
START_DELAY_S = 3.0  # every process is connected and subscribed before tick 0


def _payload(n: int, seq: int) -> bytes:
    """msgpack of about ``n`` bytes: a header and a float vector, like corral's messages."""
    return msgspec.msgpack.encode({"hdr": ["x", 0, seq, time.time()], "v": [0.5] * max(1, (n - 40) // 9)})


def _loop(period_s: float, n: int, t0: float, phase_s: float, work) -> list[float]:
    """Sleep to ``t0 + k P + phase`` and call ``work(k)``; the lateness of each wake-up."""
    late = []
    for k in range(n):
        slot = t0 + k * period_s + phase_s
        if (left := slot - time.monotonic()) > 0:
            time.sleep(left)
        late.append(time.monotonic() - slot)
        work(k)
    return late


def _seq(data: bytes) -> int:
    return msgspec.msgpack.decode(data)["hdr"][2]


def lockstep_node(role: str, ident: int, args: argparse.Namespace, sc, bus, pre: str) -> tuple[float, float]:
    """``--clock lockstep``: one process's loop; returns (loop wall s, loop CPU s)."""
    n = int(args.duration * args.rate)
    q: queue.SimpleQueue = queue.SimpleQueue()
    put = q.put
    if role == "world":
        tick = bus.publisher(f"{pre}/world/tick")
        bus.subscribe(f"{pre}/agent/*/cmd", lambda _k, d: put(_seq(d)))
        size = TICK_BYTES_PER_AGENT * (len(sc.follower_ids) + len(sc.leader_ids))
        m = len(sc.follower_ids)
        time.sleep(max(0.0, args.t0 - time.time()))
        pause_gc()
        w0, c0 = time.monotonic(), time.process_time()
        held: dict[int, int] = {}
        for k in range(n):
            tick(_payload(size, k))
            while held.get(k, 0) < m:
                try:
                    s = q.get(timeout=2.0)
                except queue.Empty:  # a follower subscribed after the tick went out (a slow start): again
                    tick(_payload(size, k))
                    continue
                held[s] = held.get(s, 0) + 1
        tick(_payload(size, n))  # the last: every follower ends
        return time.monotonic() - w0, time.process_time() - c0
    if role == "leaders":
        pubs = [bus.publisher(f"{pre}/leader/{i}/state") for i in sc.leader_ids]
        bus.subscribe(f"{pre}/world/tick", lambda _k, d: put(_seq(d)))
        time.sleep(max(0.0, args.t0 - time.time()))
        pause_gc()
        w0, c0 = time.monotonic(), time.process_time()
        done = -1
        while (k := q.get(timeout=30)) < n:
            if k <= done:  # the world put this tick again (a slow start)
                continue
            done = k
            for p in pubs:
                p(_payload(STATE_BYTES, k))
        return time.monotonic() - w0, time.process_time() - c0
    # follower: its state on the tick, then its in-neighbours' states of the tick before, then its command
    ins = sorted({e[0] for dc in sc.delay_class for e in dc.edges if e[1] == ident})
    kind = {i: "leader" if i in sc.leader_ids else "agent" for i in ins}
    bus.subscribe(f"{pre}/world/tick", lambda _k, d: put(("tick", _seq(d))))
    for i in ins:
        bus.subscribe(f"{pre}/{kind[i]}/{i}/state", lambda _k, d: put(("state", _seq(d))))
    state, cmd = bus.publisher(f"{pre}/agent/{ident}/state"), bus.publisher(f"{pre}/agent/{ident}/cmd")
    time.sleep(max(0.0, args.t0 - time.time()))
    pause_gc()
    w0, c0 = time.monotonic(), time.process_time()
    have: dict[int, int] = {}
    k = -1
    while k < n:
        tag, s = q.get(timeout=30)
        if tag == "state":
            have[s] = have.get(s, 0) + 1
            continue
        if s <= k:  # the world put this tick again (a slow start): done already
            continue
        k = s
        if k >= n:
            break
        state(_payload(STATE_BYTES, k))
        while k > 0 and have.get(k - 1, 0) < len(ins):
            tag, s = q.get(timeout=30)
            if tag == "state":
                have[s] = have.get(s, 0) + 1
        cmd(_payload(CMD_BYTES, k))
    return time.monotonic() - w0, time.process_time() - c0


def node(role: str, ident: int, args: argparse.Namespace) -> None:
    """One process of the swarm: its loop, then one JSON line (CPU and lateness) on stdout."""
    sc = load_scenario(args.scenario)
    period, n = 1.0 / args.rate, int(args.duration * args.rate)
    pre = f"floor/{args.run}"
    bus = open_bus(BusConf(mode="client", connect=(args.connect,), listen=()))
    decode = msgspec.msgpack.decode
    if args.clock == "lockstep" and role != "recorder":
        wall, cpu = lockstep_node(role, ident, args, sc, bus, pre)
        print(json.dumps({"role": role, "id": ident, "cpu_ms_per_tick": 1e3 * cpu / n, "wall_s": wall,
                          "late_ms": [0.0], "missed": 0}), flush=True)
        bus.close()
        return
    if role == "world":
        tick = bus.publisher(f"{pre}/world/tick", drop=True)
        cmds = bus.subscribe_polled(f"{pre}/agent/*/cmd", 1 << 12)
        size = TICK_BYTES_PER_AGENT * (len(sc.follower_ids) + len(sc.leader_ids))

        def work(k: int) -> None:
            while (got := cmds.try_recv()) is not None:
                decode(got[1])
            tick(_payload(size, k))
        phase = 0.0
    elif role == "leaders":
        pubs = [bus.publisher(f"{pre}/leader/{i}/state") for i in sc.leader_ids]

        def work(k: int) -> None:
            for p in pubs:
                p(_payload(STATE_BYTES, k))
        phase = 0.1 * period
    elif role == "follower":
        ins = sorted({e[0] for dc in sc.delay_class for e in dc.edges if e[1] == ident})
        kind = {i: "leader" if i in sc.leader_ids else "agent" for i in ins}
        subs = [bus.subscribe_polled(f"{pre}/world/tick", 64)]
        subs += [bus.subscribe_polled(f"{pre}/{kind[i]}/{i}/state", 64) for i in ins]
        state, cmd = bus.publisher(f"{pre}/agent/{ident}/state"), bus.publisher(f"{pre}/agent/{ident}/cmd")

        def work(k: int) -> None:
            for s in subs:
                while (got := s.try_recv()) is not None:
                    decode(got[1])
            state(_payload(STATE_BYTES, k))
            cmd(_payload(CMD_BYTES, k))
        m = len(sc.follower_ids)
        phase = period * (0.2 + 0.5 * (sc.follower_ids.index(ident) / (m - 1) if m > 1 else 0.0))
    else:  # recorder: everything, drained every 20 ms as corral's bus recorder does
        sub = bus.subscribe_polled(f"{pre}/**", 1 << 16)
        last_tick = int(args.duration * args.rate)  # lockstep: the world's last tick message ends the run
        tick_key = f"{pre}/world/tick"
        done = [False]

        def work(k: int) -> None:
            while (got := sub.try_recv()) is not None:
                if got[0] == tick_key and args.clock == "lockstep" and _seq(got[1]) >= last_tick:
                    done[0] = True
        period, n, phase = 0.02, int(args.duration / 0.02), 0.0
        if args.clock == "lockstep":
            n = 10**9
            inner = work

            def work(k: int) -> None:
                inner(k)
                if done[0]:
                    raise StopIteration
    time.sleep(max(0.0, args.t0 - time.time()))
    pause_gc()  # as corral's loops: the collector between ticks only
    r0 = resource.getrusage(resource.RUSAGE_SELF)
    late: list[float] = []
    try:
        late = _loop(period, n, time.monotonic(), phase, work)
    except StopIteration:
        pass
    r1 = resource.getrusage(resource.RUSAGE_SELF)
    cpu = (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime)
    ticks = int(args.duration * args.rate)
    print(json.dumps({"role": role, "id": ident, "cpu_ms_per_tick": 1e3 * cpu / ticks,
                      "late_ms": [1e3 * x for x in late], "missed": sum(x > period for x in late)}), flush=True)
    bus.close()


def inproc_wall_s(args: argparse.Namespace) -> float:
    """Loop wall of the in-process run of the same scenario and duration (corral's own work, one process)."""
    from corral.inproc import Swarm

    sc = load_scenario(args.scenario)
    sc = msgspec.structs.replace(sc, run=msgspec.structs.replace(sc.run, duration_s=args.duration))
    swarm = Swarm(sc, record_every=10**9)
    t0 = time.perf_counter()
    for _ in range(round(args.duration / sc.run.control_period_s)):
        swarm.step()
    return time.perf_counter() - t0


def _proc_cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as fh:
        f = fh.read().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def run(args: argparse.Namespace) -> dict:
    """Start the router and the swarm, wait for them; per-kind CPU per tick and the followers' lateness."""
    sc = load_scenario(args.scenario)
    inproc = inproc_wall_s(args) if args.clock == "lockstep" else None  # before the swarm: nothing beside it
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = subprocess.Popen([sys.executable, "-m", "corral.cli", "router", "--listen", endpoint,
                               "--log-level", "WARNING"], stdout=subprocess.DEVNULL)
    time.sleep(1.0)
    env = dict(os.environ, ZENOH_RUNTIME=os.environ.get("ZENOH_RUNTIME", NODE_ZENOH_RUNTIME))
    # every process subscribed before tick 0: Python's start-up of each takes seconds on a loaded host
    t0 = time.time() + START_DELAY_S + (0.15 + 0.1 * os.getloadavg()[0]) * len(sc.follower_ids)
    base = [sys.executable, __file__, "--scenario", args.scenario, "--duration", str(args.duration),
            "--rate", str(args.rate), "--clock", args.clock, "--connect", endpoint, "--run", f"r{os.getpid()}", "--t0", repr(t0)]
    roles = [("world", 0), ("leaders", 0)] + [("follower", i) for i in sc.follower_ids]
    roles += [("recorder", 0)] if args.recorder else []
    kids = [subprocess.Popen(base + ["--role", r, "--id", str(i)], stdout=subprocess.PIPE, text=True, env=env)
            for r, i in roles]
    try:
        time.sleep(max(0.0, t0 - time.time()))
        c0 = _proc_cpu_s(router.pid)
        outs = []
        for k in kids:
            out, _ = k.communicate(timeout=max(0.0, t0 - time.time()) + args.duration + 60 + START_DELAY_S)
            outs.append(json.loads(out.strip().splitlines()[-1]))
        c1 = _proc_cpu_s(router.pid)
    finally:  # a swarm that hangs (a lost tick on a host too loaded to start it in time) is not left behind
        for k in kids:
            if k.poll() is None:
                k.kill()
        router.terminate()
        router.wait(timeout=20)
    ticks = args.duration * args.rate
    return {"outs": outs, "router_cpu_ms_per_tick": 1e3 * (c1 - c0) / ticks, "inproc_wall_s": inproc}


def figures(scenario: str, duration_s: float, rate_hz: float, clock: str = "realtime", recorder: bool = True) -> dict:
    """The floor of one configuration as the figures ``bench_zenoh.py`` puts beside corral's row:
    CPU per tick of the mean follower and of the world (ms), the lockstep loop wall (s, else None),
    the followers' periods missed (% of follower-ticks) and slot lateness p99 (ms)."""
    args = argparse.Namespace(scenario=scenario, duration=duration_s, rate=rate_hz, clock=clock, recorder=recorder)
    try:
        res = run(args)
    except (subprocess.TimeoutExpired, ValueError, IndexError, StopIteration) as exc:
        return {"failed": f"{type(exc).__name__}: {str(exc)[:80]}"}
    outs = res["outs"]
    fol = [o for o in outs if o["role"] == "follower"]
    world = next(o for o in outs if o["role"] == "world")
    late = np.concatenate([o["late_ms"] for o in fol]) if fol else np.zeros(1)
    ticks = duration_s * rate_hz
    return {"follower_cpu_ms": float(np.mean([o["cpu_ms_per_tick"] for o in fol])),
            "world_cpu_ms": float(world["cpu_ms_per_tick"]), "router_cpu_ms": res["router_cpu_ms_per_tick"],
            "wall_s": world.get("wall_s"), "inproc_wall_s": res["inproc_wall_s"],
            "missed_pct": 100.0 * sum(o["missed"] for o in fol) / max(ticks * len(fol), 1),
            "late_p99_ms": float(np.percentile(late, 99)) if clock != "lockstep" else 0.0}


def table(res: dict, args: argparse.Namespace) -> Table:
    how = "lockstep" if args.clock == "lockstep" else f"at {args.rate:g} Hz"
    t = Table(title=f"The bus's floor: {args.scenario}'s messages {how}, {args.duration:g} s, no corral work")
    for col in ("process", "n", "cpu/tick ms (each)", "cpu/tick ms (all)", "slot late p50 / p99 / max ms", "missed"):
        t.add_column(col, justify="right")
    total = res["router_cpu_ms_per_tick"]
    t.add_row("router", "1", f"{total:.3f}", f"{total:.2f}", "-", "-")
    for role in ("world", "leaders", "follower", "recorder"):
        rows = [o for o in res["outs"] if o["role"] == role]
        if not rows:
            continue
        cpu = [o["cpu_ms_per_tick"] for o in rows]
        late = np.concatenate([o["late_ms"] for o in rows])
        total += sum(cpu)
        lateness = "-" if args.clock == "lockstep" or not len(late) else \
            " / ".join(f"{np.percentile(late, p):.2f}" for p in (50, 99, 100))
        t.add_row(role, str(len(rows)), f"{np.mean(cpu):.3f}", f"{sum(cpu):.2f}", lateness,
                  "-" if args.clock == "lockstep" else str(sum(o["missed"] for o in rows)))
    wall = next((o["wall_s"] for o in res["outs"] if o["role"] == "world" and "wall_s" in o), None)
    per_tick_ms = 1e3 * wall / (args.duration * args.rate) if wall else 1e3 / args.rate
    t.add_row("all", "", "", f"{total:.2f}", f"= {total / per_tick_ms:.2f} cores", "")
    if wall and res.get("inproc_wall_s"):
        t.caption = (f"lockstep: loop wall {wall:.1f} s for {args.duration:g} s simulated "
                     f"({1e3 * wall / (args.duration * args.rate):.2f} ms/tick); the in-process corral run of the same "
                     f"scenario: {res['inproc_wall_s']:.1f} s; floor ratio {wall / res['inproc_wall_s']:.2f}")
    return t


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--rate", type=float, default=50.0)
    p.add_argument("--scenario", default="scenarios/paper.toml")
    p.add_argument("--followers", type=int, default=0,
                   help="instead of --scenario: the generated scenario of seed 1 with N followers (bench_zenoh's scaleN)")
    p.add_argument("--clock", choices=["realtime", "lockstep"], default="realtime")
    p.add_argument("--recorder", action=argparse.BooleanOptionalAction, default=True)
    p.add_argument("--json", default=None)
    p.add_argument("--role", default=None, help=argparse.SUPPRESS)
    p.add_argument("--id", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--connect", default="", help=argparse.SUPPRESS)
    p.add_argument("--run", default="floor", help=argparse.SUPPRESS)
    p.add_argument("--t0", type=float, default=0.0, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.role:
        node(args.role, args.id, args)
        return
    if args.followers:
        from corral.generate_cli import write_generated

        args.scenario = str(write_generated(1, Path(tempfile.mkdtemp(prefix="bus_floor_")) / f"scale{args.followers}.toml",
                                            args.duration, args.followers))
    res = run(args)
    Console().print(table(res, args))
    if args.json:
        Path(args.json).write_text(json.dumps({k: v for k, v in res.items()}, default=str))


if __name__ == "__main__":
    main()
