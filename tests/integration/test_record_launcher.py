"""``corral run --transport zenoh`` records the bus into DIR/recording.mcap (the bus recorder child)."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

import zenoh  # noqa: F401  (a declared dependency: an import error must fail, not skip)
from corral.record.recover import read_mcap  # noqa: E402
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
    assert counts[f"{prefix}/world/tick"] == steps, counts
    for fid in sc.follower_ids:
        assert counts[f"{prefix}/agent/{fid}/state"] >= steps, counts
        assert counts[f"{prefix}/agent/{fid}/cmd"] == steps, counts
    for lid in sc.leader_ids:
        topic = f"{prefix}/leader/{lid}/state"
        bodies = [json.loads(m.data) for m in rec.messages if rec.channels[m.channel_id].topic == topic]
        seqs = {b["hdr"][2] for b in bodies if b["kind"] == "state"}  # hdr = [sender, incarnation, seq, t_send]
        assert set(range(steps)) <= seqs, f"{topic}: missing seqs {sorted(set(range(steps)) - seqs)[:20]}"
    assert counts[f"{prefix}/meta/scenario"] == 1
    assert counts[f"{prefix}/ctl/world"] >= 2  # start ... stop
    # every key the recorder wrote belongs to this run
    assert all(topic.startswith(prefix + "/") for topic in counts)
