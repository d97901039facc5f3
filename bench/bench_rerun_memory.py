"""Memory of the Rerun sink over a long run: one recording stream against segments.

    python bench/bench_rerun_memory.py [--hours 1] [--segment-s 600] [--batch 5] [--scenario scenarios/paper.toml]

Feeds :class:`corral.viz.RerunSink` (inline, no thread: the numbers are the sink's, not a
queue's) with frames of the scenario's shapes at its recording rate (every 10 control periods:
5 frames per simulated second at 50 Hz) for ``--hours`` of simulated time, once with one stream
(``segment_s=None``) and once with a new stream every ``--segment-s``, each in a fresh process.
``--batch 5`` sends the buffered columns every 5 frames: what a real-time world does (it flushes
every ``flush_s`` = 1 s of wall time, 5 frames at 50 Hz); the memory the stream holds grows with
the number of chunks sent, so the batch decides the slope.
Prints the anonymous RSS (``RssAnon``) after start-up, every simulated 10 minutes and at the end,
and the growth per simulated hour.  Why: the SDK's recording stream holds memory for every chunk
it logged until it is disconnected (rerun-io/rerun#12623); a soak's world logs for hours.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def rss_anon_mb() -> float:
    with open("/proc/self/status", encoding="ascii") as f:
        return next(int(x.split()[1]) for x in f if x.startswith("RssAnon:")) / 1024.0


def child(scenario: str, hours: float, segment_s: float | None, batch: int) -> dict:
    """One sink, one process: RssAnon samples [(simulated s, MB)]."""
    import numpy as np

    from corral.viz import RerunSink
    from corral.viz.rerun_sink import barrier_labels
    from wire.scenario import load_scenario

    sc = load_scenario(Path(scenario))
    m, nl, no = len(sc.follower), len(sc.leader), len(sc.obstacle)
    nb, nc = len(barrier_labels(sc)), len(sc.delay_class)
    period = 10 * sc.run.control_period_s
    rng = np.random.default_rng(0)
    samples = []
    with tempfile.TemporaryDirectory() as d:
        sink = RerunSink(sc, Path(d), threaded=False, segment_s=segment_s, batch=batch)
        samples.append((0.0, rss_anon_mb()))
        n = int(hours * 3600.0 / period)
        for k in range(n):
            t = k * period
            q = 60 + rng.normal(size=(m, 2))
            sink.frame({"t": t, "q": q, "dq": rng.normal(size=(m, 2)), "target": q + 0.1,
                        "leaders": 60 + rng.normal(size=(nl, 2)), "obstacles": 50 + rng.normal(size=(no, 2)),
                        "s": rng.uniform(1, 100, size=(m, nb)), "err": rng.uniform(0, 1, size=m),
                        "tau": rng.normal(size=(m, 2)), "mode": rng.uniform(size=m) < 0.1,
                        "theta_hat": np.ones((m, 3)), "delay": np.full(nc, 0.1)})
            if (k + 1) % int(600.0 / period) == 0:
                samples.append((t + period, rss_anon_mb()))
        samples.append((n * period, rss_anon_mb()))
        sink.close()
        samples.append((n * period, rss_anon_mb()))
        files = len(sink.segment_paths)
    return {"samples": samples, "files": files}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--hours", type=float, default=1.0)
    p.add_argument("--segment-s", type=float, default=600.0)
    p.add_argument("--batch", type=int, default=5)
    p.add_argument("--scenario", default=str(ROOT / "scenarios" / "paper.toml"))
    p.add_argument("--child", default=None, help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.child is not None:
        seg = None if a.child == "none" else float(a.child)
        print(json.dumps(child(a.scenario, a.hours, seg, a.batch)))
        return 0
    from rich.console import Console
    from rich.table import Table

    rows = {}
    for label, seg in (("one stream", "none"), (f"segments of {a.segment_s:.0f} s", str(a.segment_s))):
        out = subprocess.run([sys.executable, __file__, "--child", seg, "--hours", str(a.hours), "--batch", str(a.batch),
                              "--scenario", a.scenario],
                             capture_output=True, text=True, check=True)
        rows[label] = json.loads(out.stdout.strip().splitlines()[-1])
    table = Table(title=f"RerunSink RssAnon (MB) over {a.hours:g} h of simulated frames, {Path(a.scenario).name}, "
                        f"columns sent every {a.batch} frames")
    table.add_column("sink")
    table.add_column("files", justify="right")
    first = next(iter(rows.values()))["samples"]
    for i, (t, _) in enumerate(first):
        table.add_column("closed" if i == len(first) - 1 else f"{t / 60:.0f} min", justify="right")
    table.add_column("growth MB/h (after start-up)", justify="right")
    for label, r in rows.items():
        s = r["samples"]
        growth = (s[-2][1] - s[0][1]) / max(a.hours, 1e-9)  # before the close gives it back
        table.add_row(label, str(r["files"]), *[f"{mb:.1f}" for _, mb in s], f"{growth:.1f}")
    Console(width=200).print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
