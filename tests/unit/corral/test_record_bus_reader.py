"""Reading bus recordings of both formats: msgpack wire bytes (now) and JSON (older versions).

``tests/data/bus_recording_json.mcap`` was written by the bus recorder of commit 379fc32
(the one that re-encoded every message as JSON): 21 ticks of random world ticks,
commands and leader states of the paper scenario, run ``old``, plus a ctl stop.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from corral.record.bus_reader import frames_from_bus, is_bus_recording, wire_messages
from corral.record.frames import scenario_from_recovered
from corral.record.mcap_recorder import McapRecorder
from corral.record.recover import Recovered, read_mcap
from wire.codec import encode
from wire.messages import CmdMsg, StateMsg, TickMsg

ROOT = Path(__file__).resolve().parents[3]
OLD_JSON = ROOT / "tests" / "data" / "bus_recording_json.mcap"


@pytest.fixture(scope="module")
def old() -> Recovered:
    rec = read_mcap(OLD_JSON)
    assert rec.complete
    assert {c.message_encoding for c in rec.channels.values()} == {"json"}
    return rec


def as_msgpack_recording(old: Recovered, path: Path) -> Recovered:
    """The same messages in today's format: msgpack wire bytes on msgpack channels, same schemas and times."""
    rec = McapRecorder(path)
    for ch in old.channels.values():
        s = old.schemas[ch.schema_id]
        rec.add_channel(ch.topic, s.name, s.data, message_encoding="json" if ch.topic.endswith("/meta/scenario")
                        else "msgpack")
    wire = {id(m): msg for _t, msg, m in wire_messages(old)}
    for m in old.messages:
        data = encode(wire[id(m)]) if id(m) in wire else m.data
        rec.publish(old.topic_of(m), data, m.log_time, m.publish_time)
    assert rec.close().written == len(old.messages)
    return read_mcap(path)


def test_old_json_recording_decodes_to_the_messages_it_holds(old: Recovered) -> None:
    got = list(wire_messages(old))
    # every wire message (all but the scenario), each checked against a plain JSON parse of the payload
    assert len(got) == len(old.messages) - 1
    kinds = {type(msg) for _t, msg, _m in got}
    assert kinds >= {TickMsg, CmdMsg, StateMsg}
    for topic, msg, m in got:
        body = json.loads(m.data)
        assert body["kind"] == msg.__struct_config__.tag and topic == old.topic_of(m)
        assert body["hdr"] == [msg.hdr.sender, msg.hdr.incarnation, msg.hdr.seq, msg.hdr.t_send]
        if isinstance(msg, TickMsg):
            assert body["q"] == msg.q and body["t_s"] == msg.t_s
        elif isinstance(msg, CmdMsg):
            assert body["s"] == msg.s and body["mode"] == msg.mode and body["tau"] == msg.tau
    assert is_bus_recording(old)


def test_frames_are_the_same_from_both_formats(old: Recovered, tmp_path: Path) -> None:
    new = as_msgpack_recording(old, tmp_path / "recording.mcap")
    assert {c.message_encoding for c in new.channels.values()} == {"json", "msgpack"}
    sc, _ = scenario_from_recovered(old)
    a, b = frames_from_bus(old, sc, every=10), frames_from_bus(new, sc, every=10)
    assert [f["t"] for f in a] == [0.0, 10 * sc.run.control_period_s, 20 * sc.run.control_period_s]
    assert len(a) == len(b) == 3
    for fa, fb in zip(a, b):
        assert set(fa) == set(fb)
        for key in fa:
            np.testing.assert_array_equal(fa[key], fb[key], err_msg=key)
    # an independent reading of one frame: the JSON of tick 10 and of agent 1's command at tick 10
    tick = next(json.loads(m.data) for m in old.messages
                if old.topic_of(m).endswith("/world/tick") and json.loads(m.data)["hdr"][2] == 10)
    np.testing.assert_array_equal(a[1]["q"], np.array(tick["q"]))
    i = sc.follower_ids.index(1)
    cmd = next(json.loads(m.data) for m in old.messages
               if old.topic_of(m).endswith("/agent/1/cmd") and json.loads(m.data)["hdr"][2] == 10)
    np.testing.assert_array_equal(a[1]["s"][i], cmd["s"])
    assert a[1]["mode"][i] == (cmd["mode"] in ("qp", "slack", "brake"))
    assert a[1]["fallback"][i] == (cmd["mode"] == "brake")


def test_replay_to_rerun_reads_both_formats(old: Recovered, tmp_path: Path) -> None:
    from corral.replay_cli import replay_to_rerun

    as_msgpack_recording(old, tmp_path / "new.mcap")
    for name, path in (("old", OLD_JSON), ("new", tmp_path / "new.mcap")):
        res = replay_to_rerun(path, rrd=tmp_path / f"{name}.rrd")
        assert res["source"] == "bus" and res["frames"] == 3 and res["complete"], name
        assert (tmp_path / f"{name}.rrd").stat().st_size > 1000


def test_rejected_payloads_are_skipped_and_counted(old: Recovered, tmp_path: Path, caplog) -> None:
    new = as_msgpack_recording(old, tmp_path / "recording.mcap")
    tick = next(m for m in new.messages if new.topic_of(m).endswith("/world/tick"))
    tick.data = tick.data[:-3]  # a torn payload (what a corrupted file could hold)
    n_before = sum(1 for _ in wire_messages(old))
    with caplog.at_level("WARNING", logger="corral.record.bus"):
        n_after = sum(1 for _ in wire_messages(new))
    assert n_after == n_before - 1
    assert "1 payloads rejected" in caplog.text


def test_to_json_after_the_run_keeps_every_message(old: Recovered, tmp_path: Path) -> None:
    from corral.record.bus_reader import main as reader_main

    new = as_msgpack_recording(old, tmp_path / "recording.mcap")
    assert reader_main([str(tmp_path / "recording.mcap"), "--json", str(tmp_path / "copy.mcap")]) == 0
    back = read_mcap(tmp_path / "copy.mcap")
    assert back.complete
    assert {c.message_encoding for c in back.channels.values()} == {"json"}
    assert [(t, m) for t, m, _r in wire_messages(back)] == [(t, m) for t, m, _r in wire_messages(new)]
    # the JSON copy holds what the old recorder wrote, byte for byte
    assert [m.data for m in back.messages] == [m.data for m in old.messages]
    assert [(m.log_time, m.publish_time) for m in back.messages] == [(m.log_time, m.publish_time) for m in old.messages]
