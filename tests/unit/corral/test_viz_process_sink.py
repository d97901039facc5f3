"""The sinks in a child process: the same files as in-process, a loop that never blocks, nothing lost on a kill."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from test_viz_rerun import SCENARIO, read_rrd, rows, synthetic_frames  # the Rerun sink's own readers

from corral.record.recover import read_mcap
from corral.viz import ProcessSink, open_sink
from wire.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def sc():
    return load_scenario(SCENARIO)


def wait_gone(pid: int, timeout_s: float) -> None:
    """Wait (bounded) until process ``pid`` no longer exists (it is not our child: no waitpid)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.05)
    raise AssertionError(f"process {pid} still there after {timeout_s} s")


def entity_rows(path: Path) -> dict[str, int]:
    _, chunks = read_rrd(path)
    return {ent: rows(chunks, ent) for ent in chunks}


def mcap_topics(path: Path) -> dict[str, int]:
    """Messages per topic of a properly finished MCAP file."""
    rec = read_mcap(path)
    assert rec.complete, f"{path}: no footer ({rec.error})"
    return dict(rec.counts())


def test_the_child_writes_what_the_in_process_sink_writes(sc, tmp_path: Path) -> None:
    frames = synthetic_frames(sc, n=25)
    here, there = tmp_path / "a" / "run", tmp_path / "b" / "run"  # one name: the run key comes from it
    a = open_sink(sc, here, "none", None, threaded=False)
    b = open_sink(sc, there, "none", None, child_process=True)
    assert isinstance(b, ProcessSink)
    for f in frames:
        a.frame(f)
        b.frame(f)
    a.close()
    b.close()
    assert b.dropped == 0 and b.sent == len(frames) and b.stats()["process"]["exit"] == 0
    assert entity_rows(there / "run.rrd") == entity_rows(here / "run.rrd")
    assert mcap_topics(there / "recording.mcap") == mcap_topics(here / "recording.mcap")
    stats = json.loads((there / "observability.json").read_text())
    assert stats["rerun"]["frames_logged"] == len(frames)
    assert stats["process"] == {"frames_in": len(frames), "sent": len(frames), "dropped": 0, "exit": 0}


def test_frame_never_blocks_on_a_stalled_child_and_counts_drops(sc, tmp_path: Path) -> None:
    sink = ProcessSink(sc, tmp_path, mcap=False)
    frames = synthetic_frames(sc, n=10)
    os.kill(sink._proc.pid, signal.SIGSTOP)  # a child that takes nothing more
    try:
        t0 = time.perf_counter()
        n = 0
        while sink.dropped == 0 and n < 100_000:  # fill the socket's buffer: then frames are dropped
            sink.frame(frames[n % len(frames)])
            n += 1
        for f in frames:
            sink.frame(f)
        elapsed = time.perf_counter() - t0
    finally:
        os.kill(sink._proc.pid, signal.SIGCONT)
    sink.close()
    assert sink.dropped >= len(frames), "every frame after the buffer filled was dropped"
    assert elapsed < 10.0, f"frame() blocked: {elapsed:.1f} s"
    assert sink.sent + sink.dropped == sink.frames_in == n + len(frames)
    logged = json.loads((tmp_path / "observability.json").read_text())["rerun"]["frames_logged"]
    assert logged == sink.sent, "the child logged every frame it was sent, after it resumed"


def test_a_killed_run_keeps_what_it_recorded(sc, tmp_path: Path) -> None:
    """SIGKILL the run's process: the child reads end-of-file and closes run.rrd and recording.mcap."""
    script = textwrap.dedent(f"""
        import os, signal, sys, time
        sys.path.insert(0, {str(ROOT / "tests" / "unit" / "corral")!r})
        from test_viz_rerun import synthetic_frames
        from corral.viz import open_sink
        from wire.scenario import load_scenario
        sc = load_scenario({str(SCENARIO)!r})
        sink = open_sink(sc, {str(tmp_path)!r}, "none", None, child_process=True)
        for f in synthetic_frames(sc, n=17):
            sink.frame(f)
        print(sink._proc.pid, flush=True)
        time.sleep(0.5)  # the frames are in the socket, not necessarily logged yet
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    run = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert run.returncode == -signal.SIGKILL, run.stderr
    wait_gone(int(run.stdout.split()[0]), 60.0)
    assert rows(read_rrd(tmp_path / "run.rrd")[1], "/world/followers") == 17
    assert mcap_topics(tmp_path / "recording.mcap"), "the MCAP file was closed and is readable"
    assert json.loads((tmp_path / "observability.json").read_text())["rerun"]["frames_logged"] == 17


def _sigmask(pid: int, field: str) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1], 16)
    raise AssertionError(f"no {field} in /proc/{pid}/status")


def test_the_group_signals_leave_the_recording_to_the_parent(sc, tmp_path: Path) -> None:
    """SIGINT / SIGTERM to the process group (Ctrl-C, the launcher) do not end the child: the parent
    closes it.  They are caught, not ignored: an ignored signal would stay ignored in a viewer it spawns."""
    sink = ProcessSink(sc, tmp_path, mcap=False)
    frames = synthetic_frames(sc, n=10)
    for f in frames[:5]:
        sink.frame(f)
    pid = sink._proc.pid
    deadline = time.monotonic() + 30
    while not _sigmask(pid, "SigCgt") & (1 << (signal.SIGTERM - 1)) and time.monotonic() < deadline:
        time.sleep(0.05)  # until the child has installed its handlers
    for sig in (signal.SIGINT, signal.SIGTERM):
        bit = 1 << (sig - 1)
        assert _sigmask(pid, "SigCgt") & bit and not _sigmask(pid, "SigIgn") & bit, sig.name
        os.kill(pid, sig)
    for f in frames[5:]:
        sink.frame(f)
    sink.close()
    assert sink.stats()["process"]["exit"] == 0
    assert json.loads((tmp_path / "observability.json").read_text())["rerun"]["frames_logged"] == len(frames)


def test_a_dead_child_costs_the_loop_nothing_and_is_reported(sc, tmp_path: Path) -> None:
    """The child killed mid-run: frames after it are dropped (counted), close() returns, the exit is recorded."""
    sink = ProcessSink(sc, tmp_path, mcap=False, close_timeout_s=10.0)
    frames = synthetic_frames(sc, n=6)
    for f in frames[:3]:
        sink.frame(f)
    sink._proc.kill()
    sink._proc.wait(timeout=30)
    for f in frames[3:]:
        sink.frame(f)
    t0 = time.monotonic()
    sink.close()
    assert time.monotonic() - t0 < 10.0
    stats = json.loads((tmp_path / "observability.json").read_text())
    assert stats["process"]["exit"] == -signal.SIGKILL
    assert stats["process"]["dropped"] == 3 and stats["process"]["sent"] == 3
