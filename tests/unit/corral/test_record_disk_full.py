"""A full disk (emulated ENOSPC) never stalls the recorder and leaves the file readable to its last chunk."""

from __future__ import annotations

import time

from corral.record.mcap_recorder import McapRecorder
from corral.record.recover import read_mcap
from corral.record.segments import CappedFile, segment_path, segments


def _wait(pred, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred() and time.monotonic() < deadline:
        time.sleep(0.02)


def test_enospc_drops_and_counts_and_the_file_reads_to_its_last_chunk(tmp_path) -> None:
    path = tmp_path / "recording.mcap"
    stream = CappedFile(path)
    rec = McapRecorder(path, stream=stream, flush_interval_s=0.05, poll_s=0.01)
    failures = []
    rec.on_failure = failures.append
    rec.add_channel("a", "t", {"type": "object"})
    for i in range(50):
        rec.publish("a", {"i": i}, i)
    _wait(lambda: rec.stats.flushes >= 2 and rec.stats.written == 50)
    stream.full = True
    for i in range(50, 300):
        assert rec.publish("a", {"i": i}, i)  # queued at once: the producer never waits for the disk
    _wait(lambda: rec.failed is not None)
    t0 = time.monotonic()
    stats = rec.close()
    stream.close()
    assert time.monotonic() - t0 < 5.0
    assert failures and "No space left" in str(failures[0])
    assert stats.written + stats.disk_dropped >= 250 and stats.disk_dropped > 0
    got = read_mcap(path)
    assert not got.complete and len(got.messages) >= 50  # everything flushed before the disk filled


def test_segment_names_sort_in_the_order_they_were_written(tmp_path) -> None:
    names = [segment_path(tmp_path, s, r) for s, r in ((0, 0), (0, 1), (1, 0), (1, 1), (2, 0), (10, 0))]
    for p in reversed(names):
        p.write_bytes(b"")
    (tmp_path / "recording.tmp.mcap").write_bytes(b"")
    assert [p.name for p in segments(tmp_path)] == ["recording.mcap", "recording.r1.mcap", "recording.1.mcap",
                                                    "recording.1.r1.mcap", "recording.2.mcap", "recording.10.mcap"]
