"""A killed follower's detections survive it: agent checkpoints read by corral.soak.evidence."""

from __future__ import annotations

import json
from pathlib import Path

from agent.process.loop import AgentLoop
from corral.soak.evidence import _checkpoints
from runtime.conf import RunOptions
from runtime.memory import MemoryHub
from runtime.node import Node
from wire.scenario import load_scenario

PAPER = Path(__file__).resolve().parents[3] / "scenarios" / "paper.toml"


def test_the_checkpoint_of_a_follower_is_what_its_detector_counted(tmp_path) -> None:
    sc = load_scenario(PAPER)
    node = Node("agent-3", "t", MemoryHub().bus("agent-3"), report_dir=str(tmp_path))
    loop = AgentLoop(node, sc, 3, RunOptions())
    det = loop.inbox.line.detect
    det.released(src=1, seq=10, tick=12, tick_delay_s=0.2, configured_s=0.2)
    det.released(src=1, seq=14, tick=260, tick_delay_s=0.2, configured_s=0.2)  # 3 lost: a gap at t = 5.2 s
    det.released(src=1, seq=15, tick=300, tick_delay_s=2.0, configured_s=0.2)  # 1.8 s late at t = 6 s
    loop.checkpoint()
    files = list(tmp_path.glob("*.detect.json"))
    assert [f.name for f in files] == [f"agent-3.{node.incarnation}.detect.json"]
    body = json.loads(files[0].read_text())
    assert body["detections"] == {"gap": [[5, 3]], "late": [[6, 1]]}
    # no final report from this incarnation (killed): its checkpoint counts; with the report, it does not
    assert _checkpoints(tmp_path, {}) == [body]
    assert _checkpoints(tmp_path, {"agent-3": node.incarnation}) == []
    assert _checkpoints(tmp_path, {"agent-3": node.incarnation + 1}) == [body]  # a later incarnation reported


def test_unreadable_checkpoints_are_skipped(tmp_path) -> None:
    (tmp_path / "agent-1.5.detect.json").write_text("{not json")
    (tmp_path / "agent-2.5.detect.json").write_text(json.dumps({"proc": "agent-2"}))
    assert _checkpoints(tmp_path, {}) == []


def test_a_checkpoint_is_written_again_only_when_what_it_says_changed(tmp_path) -> None:
    sc = load_scenario(PAPER)
    node = Node("agent-3", "t", MemoryHub().bus("agent-3"), report_dir=str(tmp_path))
    loop = AgentLoop(node, sc, 3, RunOptions())
    det = loop.inbox.line.detect
    loop.k = 250
    assert loop.checkpoint()  # the first one is written, even with nothing detected
    path = tmp_path / f"agent-3.{node.incarnation}.detect.json"
    assert json.loads(path.read_text())["detections"] == {}
    loop.k = 500
    assert not loop.checkpoint()  # nothing new: no write (the file says tick 250)
    assert json.loads(path.read_text())["tick"] == 250
    det.released(src=1, seq=10, tick=12, tick_delay_s=0.2, configured_s=0.2)
    det.released(src=1, seq=14, tick=260, tick_delay_s=0.2, configured_s=0.2)  # a gap at t = 5.2 s
    loop.k = 750
    assert loop.checkpoint()
    body = json.loads(path.read_text())
    assert body["tick"] == 750 and body["detections"] == {"gap": [[5, 3]]}
    loop.rejected_at[740] += 1  # a rejection is news too
    assert loop.checkpoint() and json.loads(path.read_text())["rejected_at"] == [[740, 1]]
    assert not loop.checkpoint()
