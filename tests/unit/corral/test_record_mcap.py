"""MCAP recording: channels with schemas, message counts, drops, recovery after truncation and SIGKILL."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader

from corral.record import McapRecorder, read_mcap, repair
from corral.record.frames import (
    FollowerCommand,
    FollowerState,
    McapFrameSink,
    frames_from_recovered,
    run_key,
    scenario_from_recovered,
    topics_for,
)
from wire.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[3]
SCENARIO = ROOT / "scenarios" / "paper.toml"


@pytest.fixture(scope="module")
def sc():
    return load_scenario(SCENARIO)


def synthetic_frames(sc, n: int = 25) -> list[dict]:
    rng = np.random.default_rng(1)
    m, no, nb, nc = len(sc.follower), len(sc.obstacle), len(sc.obstacle) + len(sc.constraint), len(sc.delay_class)
    return [{
        "t": 0.1 * k, "q": rng.normal(size=(m, 2)), "dq": rng.normal(size=(m, 2)), "target": rng.normal(size=(m, 2)),
        "leaders": rng.normal(size=(len(sc.leader), 2)), "obstacles": rng.normal(size=(no, 2)),
        "s": rng.uniform(-1, 10, size=(m, nb)), "err": rng.uniform(0, 3, size=m), "tau": rng.normal(size=(m, 2)),
        "mode": rng.uniform(size=m) > 0.5, "theta_hat": rng.normal(size=(m, 3)), "delay": rng.uniform(size=nc),
    } for k in range(n)]


def test_frame_sink_channels_schemas_and_counts(sc, tmp_path: Path) -> None:
    frames = synthetic_frames(sc)
    t0 = time.time_ns()
    sink = McapFrameSink(sc, tmp_path, "rid-1")
    for f in frames:
        sink.frame(f)
    sink.close()
    t1 = time.time_ns()
    path = tmp_path / "recording.mcap"
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        topics = {c.topic: c for c in summary.channels.values()}
        expected = topics_for(sc, run_key(tmp_path))
        assert set(topics) == set(expected)
        counts = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
        for topic, ch in topics.items():
            schema = summary.schemas[ch.schema_id]
            assert ch.message_encoding == "json" and schema.encoding == "jsonschema"
            assert schema.name == expected[topic][0]
            js = json.loads(schema.data)
            typ = expected[topic][1]
            assert js["type"] == "object" and set(js["properties"]) == set(typ.__struct_fields__), topic
            assert counts.get(topic, 0) == (1 if topic.endswith("/meta/scenario") else len(frames)), topic
    rec = read_mcap(path)
    assert rec.complete and rec.error is None
    assert len(rec.messages) == 1 + len(frames) * (2 * len(sc.follower) + 3)
    assert rec.metadata["corral.recorder"]["dropped"] == "0"
    for msg in rec.messages:
        topic = rec.topic_of(msg)
        assert t0 <= msg.publish_time <= t1  # publish time = wall-clock send time
        if topic.endswith("/state"):
            st = msgspec.json.decode(msg.data, type=FollowerState)
            assert msg.log_time == round(st.t * 1e9)  # log time = simulation time
        elif topic.endswith("/cmd"):
            msgspec.json.decode(msg.data, type=FollowerCommand)
    # the frames come back from the recording
    sc2, info = scenario_from_recovered(rec)
    assert sc2 == sc and info["recording_id"] == "rid-1"
    back = frames_from_recovered(rec, sc2)
    assert len(back) == len(frames)
    for a, b in zip(frames, back):
        np.testing.assert_allclose(a["q"], b["q"])
        np.testing.assert_allclose(a["s"], b["s"])
        np.testing.assert_array_equal(a["mode"], b["mode"])
        np.testing.assert_allclose(a["delay"], b["delay"])


def test_rerun_opens_the_recording(sc, tmp_path: Path) -> None:
    import rerun.chunk as rchunk
    sink = McapFrameSink(sc, tmp_path, "rid")
    for f in synthetic_frames(sc, n=5):
        sink.frame(f)
    sink.close()
    info = rchunk.McapReader(str(tmp_path / "recording.mcap")).info()
    assert info.message_count == 1 + 5 * (2 * len(sc.follower) + 3)
    assert info.channel_count == len(topics_for(sc, "x"))


class SlowStream(io.BytesIO):
    """A disk that needs ``delay`` seconds per write."""

    def __init__(self, delay: float) -> None:
        super().__init__()
        self.delay = delay

    def write(self, b) -> int:  # type: ignore[override]
        time.sleep(self.delay)
        return super().write(b)


def test_slow_disk_never_blocks_and_counts_drops() -> None:
    stream = SlowStream(0.02)
    rec = McapRecorder("unused.mcap", stream=stream, queue_size=16, chunk_size=2048, flush_interval_s=0.05)
    rec.add_channel("corral/x/agent/1/state", "S", {"type": "object"})
    n, calls = 3000, []
    t_start = time.perf_counter()
    for k in range(n):
        t0 = time.perf_counter()
        rec.publish("corral/x/agent/1/state", {"k": k, "pad": "x" * 200}, k * 10_000_000)
        calls.append(time.perf_counter() - t0)
    total = time.perf_counter() - t_start
    stats = rec.close()
    # waiting for this disk would take > 7 s (hundreds of 2 kB chunks at 20 ms per write)
    assert total < 2.0, f"publishing took {total:.2f} s: the producer waited for the disk"
    assert sorted(calls)[n // 2] < 1e-3
    assert stats.dropped > 0
    assert stats.written + stats.dropped == stats.published == n
    got = read_mcap_bytes(stream.getvalue())
    assert len(got) == stats.written
    ks = [json.loads(m.data)["k"] for m in got]
    assert ks == sorted(ks)


def read_mcap_bytes(data: bytes) -> list[Message]:
    return [r for r in StreamReader(io.BytesIO(data)).records if isinstance(r, Message)]


def _write_numbered(path: Path, n: int, chunk_size: int = 4096) -> None:
    rec = McapRecorder(path, chunk_size=chunk_size, flush_interval_s=60.0)
    for c in range(3):
        rec.add_channel(f"corral/x/agent/{c}/state", "corral.Test", {"type": "object"})
    for k in range(n):
        rec.publish(f"corral/x/agent/{k % 3}/state", {"seq": k, "v": [k * 0.5] * 8}, k * 1_000_000)
    assert rec.close().dropped == 0


def _messages_in_complete_chunks(path: Path, cut: int) -> int:
    """Messages of the chunks that end at or before byte ``cut`` (from the intact file's chunk index)."""
    data = path.read_bytes()
    with open(path, "rb") as fh:
        idx = make_reader(fh).get_summary().chunk_indexes
    total = 0
    for ci in idx:
        if ci.chunk_start_offset + ci.chunk_length <= cut:
            raw = data[ci.chunk_start_offset: ci.chunk_start_offset + ci.chunk_length]
            it = StreamReader(io.BytesIO(raw), skip_magic=True).records
            try:
                for r in it:
                    total += isinstance(r, Message)
            except EndOfFile:  # a lone chunk has no footer after it
                pass
    return total


@pytest.mark.parametrize("fraction", [0.15, 0.5, 0.83, 0.999])
def test_truncated_file_recovers_every_complete_chunk(tmp_path: Path, fraction: float) -> None:
    full = tmp_path / "full.mcap"
    _write_numbered(full, 3000)
    data = full.read_bytes()
    cut = int(len(data) * fraction)
    cut_path = tmp_path / "cut.mcap"
    cut_path.write_bytes(data[:cut])
    with pytest.raises(Exception):  # the standard seeking reader needs the footer
        with open(cut_path, "rb") as fh:
            list(make_reader(fh).iter_messages())
    rec = read_mcap(cut_path)
    expected = _messages_in_complete_chunks(full, cut)
    assert not rec.complete
    assert expected > 0
    assert len(rec.messages) == expected
    seqs = [json.loads(m.data)["seq"] for m in rec.messages]
    assert seqs == list(range(expected))  # a prefix, nothing of the torn chunk
    assert {c.topic for c in rec.channels.values()} == {f"corral/x/agent/{c}/state" for c in range(3)}
    assert all(rec.schemas[c.schema_id].encoding == "jsonschema" for c in rec.channels.values())
    # repair gives a complete file the standard reader accepts
    fixed = tmp_path / "fixed.mcap"
    repair(cut_path, fixed)
    with open(fixed, "rb") as fh:
        assert sum(1 for _ in make_reader(fh).iter_messages()) == expected


KILLED_WRITER = textwrap.dedent("""
    import sys, time
    from corral.record import McapRecorder
    rec = McapRecorder(sys.argv[1], chunk_size=1 << 20, flush_interval_s=0.05)
    for c in range(4):
        rec.add_channel(f"corral/k/agent/{c}/state", "corral.Test", {"type": "object"})
    k = 0
    while True:
        rec.publish(f"corral/k/agent/{k % 4}/state", {"seq": k, "v": [0.25] * 16}, k * 10_000_000)
        k += 1
        if k == 2000:
            print("ready", flush=True)
        time.sleep(0.0002)
""")


def test_sigkill_leaves_a_readable_recording(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", KILLED_WRITER, str(path)], stdout=subprocess.PIPE, text=True,
                            cwd=ROOT)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        time.sleep(0.3)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    rec = read_mcap(path)
    assert not rec.complete
    # chunks are closed every 50 ms, so nearly everything published before "ready" is there
    assert len(rec.messages) >= 1500, len(rec.messages)
    seqs = [json.loads(m.data)["seq"] for m in rec.messages]
    assert seqs == list(range(len(seqs)))
    assert len(rec.channels) == 4 and len(rec.schemas) == 1


def test_concurrent_producers_keep_exact_counts(tmp_path: Path) -> None:
    import threading

    rec = McapRecorder(tmp_path / "c.mcap", queue_size=64, poll_s=0.01)
    rec.add_channel("corral/x/a", "S", {"type": "object"})

    def produce(base: int) -> None:
        for k in range(2000):
            rec.publish("corral/x/a", b'{"k": 1}', base + k)

    threads = [threading.Thread(target=produce, args=(i * 10_000,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    stats = rec.close()
    assert stats.published == 8000
    assert stats.written + stats.dropped == 8000
    assert len(read_mcap(tmp_path / "c.mcap").messages) == stats.written


def test_frames_with_the_world_nodes_keys(sc, tmp_path: Path) -> None:
    """The Zenoh world node's frames carry no theta_hat and no delay: still every message, nothing lost."""
    frames = synthetic_frames(sc, n=4)
    for f in frames:
        del f["theta_hat"], f["delay"]
    sink = McapFrameSink(sc, tmp_path, "rid")
    for f in frames:
        sink.frame(f)
    sink.close()
    assert sink.recorder.stats.errors == 0
    rec = read_mcap(tmp_path / "recording.mcap")
    assert len(rec.messages) == 1 + 4 * (2 * len(sc.follower) + 3)
    back = frames_from_recovered(rec, sc)
    assert len(back) == 4
    np.testing.assert_allclose(back[2]["q"], frames[2]["q"])
