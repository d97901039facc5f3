"""``corral run --transport zenoh`` records the bus into DIR/recording.mcap (the bus recorder child)."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
import zenoh  # noqa: F401  (a declared dependency: an import error must fail, not skip)

from corral.record.bus_reader import wire_type_for_key  # noqa: E402
from corral.record.recover import read_mcap  # noqa: E402
from wire.codec import Codec  # noqa: E402
from wire.scenario import load_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
CROSSING = ROOT / "tests" / "data" / "crossing.toml"


@pytest.mark.timeout(300)
def test_zenoh_run_writes_bus_recording(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "corral.cli", "run", str(CROSSING), "--duration", "2",
                           "--out", str(out), "--quiet"], cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "ok", summary.get("failure")
    assert summary["recorder"]["rc"] == 0 and summary["recorder"]["warning"] is None, summary["recorder"]
    assert (out / "logs" / "recorder.log").is_file()
    assert (out / "run.rrd").is_file()  # still written by the world
    steps = summary["steps"]
    assert steps == round(2.0 / load_scenario(CROSSING).run.control_period_s)

    rec = read_mcap(out / "recording.mcap")
    assert rec.complete, rec.error
    assert rec.channels
    for ch in rec.channels.values():
        assert ch.schema_id in rec.schemas, f"{ch.topic} has no schema"
        assert rec.schemas[ch.schema_id].data, f"{ch.topic}: empty schema"
    counts = Counter(rec.channels[m.channel_id].topic for m in rec.messages)
    prefix = f"corral/{summary['run_id']}"
    sc = load_scenario(CROSSING)
    channels = {c.topic: c for c in rec.channels.values()}
    codec = Codec()

    def seqs_of(topic: str) -> tuple[list[int], int]:
        """hdr.seq of every recorded message on ``topic`` and the channel's decimation N."""
        ch = channels[topic]
        assert ch.message_encoding == "msgpack"
        msgs = [codec.decode(m.data) for m in rec.messages if m.channel_id == ch.id]
        assert all(isinstance(msg, wire_type_for_key(topic)) for msg in msgs), topic
        return [msg.hdr.seq for msg in msgs], int(ch.metadata.get("decimate", "1"))

    # every tick the (default) decimation keeps, exactly once; agents' states at least once per kept tick
    seqs, n = seqs_of(f"{prefix}/world/tick")
    assert seqs == list(range(0, steps, n))
    for fid in sc.follower_ids:
        seqs, n = seqs_of(f"{prefix}/agent/{fid}/cmd")
        assert sorted(seqs) == list(range(0, steps, n)), fid
        seqs, n = seqs_of(f"{prefix}/agent/{fid}/state")
        assert set(range(0, steps, n)) <= set(seqs) and all(k % n == 0 for k in seqs), fid
    for lid in sc.leader_ids:
        topic = f"{prefix}/leader/{lid}/state"
        seqs, n = seqs_of(topic)
        missing = set(range(0, steps, n)) - set(seqs)
        assert not missing, f"{topic}: missing seqs {sorted(missing)[:20]}"
    bus = rec.metadata["corral.bus"]
    assert bus["message_encoding"] == "msgpack"
    assert sum(int(v) for k, v in bus.items() if k.startswith("decimated[")) > 0  # the default decimates, and says so
    assert codec.total_rejected == 0
    assert counts[f"{prefix}/meta/scenario"] == 1
    assert counts[f"{prefix}/ctl/world"] >= 2  # start ... stop
    # every key the recorder wrote belongs to this run
    assert all(topic.startswith(prefix + "/") for topic in counts)
