"""Does observability slow the control loop?  And how fast does the MCAP recorder write?

1. Wall time of the control loop of a short in-process run of the paper scenario
   (``summary['wall_s']``: the loop only) with no sink, the Rerun sink, the MCAP
   sink and both on logging threads, both inline on the control thread, and both in
   a child process (``process``: what ``corral run`` uses); variants are interleaved, repeated,
   and reported as min / median with the ratio to "no sink".  The time spent
   inside ``frame()`` on the control thread, the control thread's CPU time
   (``time.thread_time``, robust to other load on the machine) and the whole
   process's CPU time (logging threads included) are reported too.
2. MCAP throughput: FollowerState-sized JSON messages through :class:`McapRecorder`
   (producer rate, and end-to-end rate until the file is closed).
3. Bus recorder: msgpack ``CmdMsg`` samples through the recorder's callback
   (cost per callback) and header peek + write of the bytes (end-to-end rate);
   before/after figures of the recorder are in ``bench/bench_recorder.py``.

Usage::

    .venv/bin/python bench/bench_viz.py [--duration 5] [--repeats 5] [--messages 200000] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import msgspec

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from corral.inproc import run_inproc  # noqa: E402
from corral.record.mcap_recorder import McapRecorder  # noqa: E402
from corral.viz import open_sink  # noqa: E402
from wire.scenario import load_scenario  # noqa: E402

#: "inline": both sinks on the control thread; "process": both in a child process (what the CLIs use)
VARIANTS = ("none", "rerun", "mcap", "rerun+mcap", "inline", "process")


class Timed:
    """Wraps a sink and accumulates the time spent in its ``frame`` on the caller's thread."""

    def __init__(self, sink) -> None:
        self.sink = sink
        self.ns = 0
        self.n = 0

    def frame(self, f: dict) -> None:
        t0 = time.perf_counter_ns()
        self.sink.frame(f)
        self.ns += time.perf_counter_ns() - t0
        self.n += 1


def one_run(sc, variant: str) -> tuple[float, float, float, float, float]:
    """(loop wall s, close s, mean us per frame() call, control-thread CPU s, process CPU s) of one run."""
    with tempfile.TemporaryDirectory() as d:
        sink = None
        if variant in ("inline", "process"):
            sink = Timed(open_sink(sc, Path(d), "none", None, threaded=False, child_process=variant == "process"))
        elif variant != "none":
            sink = Timed(open_sink(sc, Path(d), "none", None, rerun="rerun" in variant, mcap="mcap" in variant))
        th0, pr0 = time.thread_time(), time.process_time()
        res = run_inproc(sc, on_frame=sink.frame if sink else None)
        t0 = time.perf_counter()
        if sink:
            sink.sink.close()
        close_s = time.perf_counter() - t0
        th, pr = time.thread_time() - th0, time.process_time() - pr0
        per = sink.ns / max(sink.n, 1) / 1e3 if sink else 0.0
        return float(res.summary["wall_s"]), close_s, per, th, pr


def bench_sinks(duration: float, repeats: int) -> list[dict]:
    sc = load_scenario(ROOT / "scenarios" / "paper.toml")
    sc = msgspec.structs.replace(sc, run=msgspec.structs.replace(sc.run, duration_s=duration))
    one_run(sc, "rerun+mcap")  # warm-up: imports, path tables
    walls: dict[str, list[float]] = {v: [] for v in VARIANTS}
    closes: dict[str, list[float]] = {v: [] for v in VARIANTS}
    calls: dict[str, list[float]] = {v: [] for v in VARIANTS}
    thread_cpu: dict[str, list[float]] = {v: [] for v in VARIANTS}
    proc_cpu: dict[str, list[float]] = {v: [] for v in VARIANTS}
    for _ in range(repeats):
        for v in VARIANTS:  # interleaved: drifts of the machine hit every variant alike
            w, c, p, th, pr = one_run(sc, v)
            walls[v].append(w)
            closes[v].append(c)
            calls[v].append(p)
            thread_cpu[v].append(th)
            proc_cpu[v].append(pr)
    base_min, base_med = min(walls["none"]), statistics.median(walls["none"])
    rows = []
    for v in VARIANTS:
        rows.append({
            "variant": v, "min_s": min(walls[v]), "median_s": statistics.median(walls[v]),
            "ratio_min": min(walls[v]) / base_min, "ratio_median": statistics.median(walls[v]) / base_med,
            "frame_call_us": statistics.median(calls[v]), "close_s": statistics.median(closes[v]),
            "control_thread_cpu_s": min(thread_cpu[v]), "process_cpu_s": min(proc_cpu[v]),
            "cpu_ratio": min(thread_cpu[v]) / min(thread_cpu["none"]),
        })
    return rows


def bench_mcap(n: int) -> dict:
    payload = {"t": 1.0, "id": 3, "q": [15.123456789, 60.98765432], "dq": [0.1, -0.2], "target": [20.0, 61.0],
               "err": 5.0, "s": [123.4] * 8, "filter_active": False, "theta_hat": [1.0, 0.1, 0.5]}
    data = msgspec.json.encode(payload)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "bench.mcap"
        rec = McapRecorder(path, queue_size=1 << 20)
        for i in range(10):
            rec.add_channel(f"corral/b/agent/{i}/state", "corral.FollowerState", {"type": "object"})
        t0 = time.perf_counter()
        for k in range(n):
            rec.publish(f"corral/b/agent/{k % 10}/state", data, k * 1_000_000)
        t1 = time.perf_counter()
        stats = rec.close()
        t2 = time.perf_counter()
        size = path.stat().st_size
    return {"messages": n, "payload_bytes": len(data), "producer_msgs_per_s": n / (t1 - t0),
            "end_to_end_msgs_per_s": stats.written / (t2 - t0), "MB_per_s_payload": stats.bytes / (t2 - t0) / 1e6,
            "file_MB": size / 1e6, "compression_ratio": stats.bytes / max(size, 1), "dropped": stats.dropped}


class _FakeSession:
    """Just enough of a zenoh.Session for :class:`BusRecorder` (the bench feeds samples by hand)."""

    class _Handle:
        def undeclare(self) -> None:
            pass

    class _Sub(_Handle):
        def __init__(self) -> None:
            self.held: list = []

        def try_recv(self):  # noqa: ANN201
            return self.held.pop() if self.held else None

    def declare_subscriber(self, key, handler):  # noqa: ANN001, ANN201
        self.sub = self._Sub()
        return self.sub

    def liveliness(self):  # noqa: ANN201
        return self

    def declare_token(self, key):  # noqa: ANN001, ANN201
        return self._Handle()


class _Sample:
    def __init__(self, key: str, data: bytes) -> None:
        self.key_expr = key

        class _P:
            def to_bytes(self_inner) -> bytes:  # noqa: N805
                return data

        self.payload = _P()


def bench_bus(n: int) -> dict:
    """Bus recorder: msgpack CmdMsg samples -> header peek + MCAP, bytes unchanged (poll cost per message, end-to-end rate)."""
    from corral.record.bus_recorder import BusRecorder
    from wire.codec import encode, header
    from wire.messages import CmdMsg

    samples = [_Sample(f"corral/b/agent/{i}/cmd", encode(CmdMsg(hdr=header(f"agent-{i}", 0, k, time.time()),
                                                                  agent_id=i, tau=[1.5, -2.25], mode="nominal",
                                                                  s=[100.0] * 8, step_ns=90_000, qp_ns=0, stale=0)))
               for k in range(100) for i in range(1, 11)]
    with tempfile.TemporaryDirectory() as d:
        session = _FakeSession()
        rec = BusRecorder(session, "b", Path(d), 0.01, None, queue_size=1 << 20)
        t0 = time.perf_counter()
        for k in range(0, n, 100):  # polled in batches of 100 (about one tick of a 50-follower swarm)
            session.sub.held = [samples[(k + j) % len(samples)] for j in range(min(100, n - k))][::-1]
            rec.poll()
        t1 = time.perf_counter()
        stats = rec.close()
        t2 = time.perf_counter()
    return {"messages": n, "poll_us": (t1 - t0) / n * 1e6, "end_to_end_msgs_per_s": stats["written"] / (t2 - t0),
            "dropped": stats["dropped"], "rejected": sum(v for k, v in stats.items() if k.startswith("rejected_"))}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--duration", type=float, default=5.0, help="simulated seconds per run (default 5)")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--messages", type=int, default=200_000)
    p.add_argument("--json", help="also write the results here")
    args = p.parse_args(argv)
    from rich.console import Console
    from rich.table import Table

    console = Console(width=160)
    rows = bench_sinks(args.duration, args.repeats)
    t = Table(title=f"control loop wall time, {args.duration:g} s simulated, {args.repeats} repeats (loop only)")
    for col in ("variant", "min s", "median s", "ratio (min)", "ratio (median)", "frame() us", "close s",
                "control-thread CPU s", "CPU ratio", "process CPU s"):
        t.add_column(col, justify="left" if col == "variant" else "right")
    for r in rows:
        t.add_row(r["variant"], f"{r['min_s']:.3f}", f"{r['median_s']:.3f}", f"{r['ratio_min']:.3f}",
                  f"{r['ratio_median']:.3f}", f"{r['frame_call_us']:.1f}", f"{r['close_s']:.3f}",
                  f"{r['control_thread_cpu_s']:.3f}", f"{r['cpu_ratio']:.3f}", f"{r['process_cpu_s']:.3f}")
    console.print(t)
    m = bench_mcap(args.messages)
    t2 = Table(title="MCAP recorder throughput (zstd chunks, JSON FollowerState payloads)")
    for k in m:
        t2.add_column(k, justify="right")
    t2.add_row(*[f"{v:,.1f}" if isinstance(v, float) else f"{v:,}" for v in m.values()])
    console.print(t2)
    b = bench_bus(min(args.messages, 100_000))
    t3 = Table(title="bus recorder (Zenoh callback -> header peek -> MCAP, msgpack bytes), CmdMsg samples")
    for k in b:
        t3.add_column(k, justify="right")
    t3.add_row(*[f"{v:,.1f}" if isinstance(v, float) else f"{v:,}" for v in b.values()])
    console.print(t3)
    if args.json:
        Path(args.json).write_text(json.dumps({"sinks": rows, "mcap": m, "bus": b}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
