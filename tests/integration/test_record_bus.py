"""The bus recorder: a Zenoh subscriber on corral/<run>/** writing one channel per key, the wire bytes unchanged."""

from __future__ import annotations

import json
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest

from corral.record.bus_recorder import (  # noqa: E402
    DEFAULT_DECIMATE,
    BusRecorder,
    frames_from_bus,
    parse_decimate,
    recorder_command,
    wire_type_for_key,
)
from corral.record.recover import read_mcap  # noqa: E402
from runtime.bus import BusConf, free_port, open_session  # noqa: E402
from wire.codec import Codec, encode, header  # noqa: E402
from wire.messages import CmdMsg, CtlMsg, StateMsg, TickMsg  # noqa: E402
from wire.scenario import load_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def test_key_types() -> None:
    assert wire_type_for_key("corral/r/agent/3/state") is StateMsg
    assert wire_type_for_key("corral/r/leader/11/state") is StateMsg
    assert wire_type_for_key("corral/r/agent/3/cmd") is CmdMsg
    assert wire_type_for_key("corral/r/world/tick") is TickMsg
    assert wire_type_for_key("corral/r/ctl/world") is CtlMsg
    assert wire_type_for_key("corral/r/alive/world") is None


def _messages(sc, n_ticks: int):
    m, nb, no = len(sc.follower), len(sc.obstacle) + len(sc.constraint), len(sc.obstacle)
    dt = sc.run.control_period_s
    out = []
    for k in range(n_ticks):
        t_send = time.time()
        q = np.full((m, 2), 10.0 + k)
        out.append(("corral/rb/world/tick", TickMsg(hdr=header("world", 0, k, t_send), t_s=k * dt, q=q.tolist(),
                                                     dq=np.zeros((m, 2)).tolist(), ob_p=np.zeros((no, 2)).tolist(),
                                                     ob_v=np.zeros((no, 2)).tolist(), ob_a=np.zeros((no, 2)).tolist())))
        for fid in sc.follower_ids:
            out.append((f"corral/rb/agent/{fid}/cmd", CmdMsg(hdr=header(f"agent-{fid}", 0, k, t_send), agent_id=fid,
                                                           tau=[1.0, 2.0], mode="qp" if fid == 1 else "nominal",
                                                           s=[float(k)] * nb, step_ns=1000, qp_ns=0, stale=0)))
        for lid in sc.leader_ids:
            out.append((f"corral/rb/leader/{lid}/state", StateMsg(hdr=header("leaders", 0, k, t_send), agent_id=lid,
                                                                 q=[60.0, 60.0], dq=[0.0, 0.0], v=[0.0, 0.0])))
    return out


def test_bus_recorder_writes_every_key(tmp_path: Path) -> None:
    sc = load_scenario(ROOT / "scenarios" / "paper.toml")
    port = free_port()
    a = open_session(BusConf(listen=(f"tcp/127.0.0.1:{port}",)))
    b = open_session(BusConf(listen=(), connect=(f"tcp/127.0.0.1:{port}",)))
    try:
        rec = BusRecorder(a, "rb", tmp_path, sc.run.control_period_s, sc)
        time.sleep(0.5)  # subscription propagates
        msgs = _messages(sc, 20)
        pubs = {}
        for key, msg in msgs:
            pubs.setdefault(key, b.declare_publisher(key)).put(encode(msg))
        b.put("corral/rb/world/tick", b"\x00garbage")  # rejected by the codec, counted
        deadline = time.time() + 10
        while rec.received < len(msgs) + 1 and time.time() < deadline:
            rec.poll()
            time.sleep(0.05)
        stats = rec.close()
    finally:
        b.close()
        a.close()
    assert sum(v for k, v in stats.items() if k.startswith("rejected_")) == 1
    assert stats["dropped"] == 0
    out = read_mcap(tmp_path / "recording.mcap")
    assert out.complete
    counts = out.counts()
    keys = {k for k, _ in msgs}
    assert set(counts) == keys | {"corral/rb/meta/scenario"}
    for key in keys:
        assert counts[key] == 20, key
        ch = next(c for c in out.channels.values() if c.topic == key)
        typ = wire_type_for_key(key)
        schema = out.schemas[ch.schema_id]
        assert schema.name == "corral.wire." + typ.__name__
        assert ch.message_encoding == "msgpack" and schema.encoding == "jsonschema"
        js = json.loads(schema.data)  # the schema describes the msgpack map: the tag and every field
        assert js["type"] == "object" and set(js["properties"]) == {"kind", *typ.__struct_fields__}, key
        assert ch.metadata.get("decimate") is None
    # every payload is the exact bytes that were put on the bus, in order per key
    sent: dict[str, list[bytes]] = {}
    for key, msg in msgs:
        sent.setdefault(key, []).append(encode(msg))
    got: dict[str, list[bytes]] = {}
    for m in out.messages:
        if out.topic_of(m) in keys:
            got.setdefault(out.topic_of(m), []).append(m.data)
    assert got == sent
    tick = [m for m in out.messages if out.topic_of(m) == "corral/rb/world/tick"]
    assert [m.log_time for m in tick] == [round(k * sc.run.control_period_s * 1e9) for k in range(20)]
    t_sends = [msg.hdr.t_send for key, msg in msgs if key == "corral/rb/world/tick"]
    assert [m.publish_time for m in tick] == [int(t * 1e9) for t in t_sends]
    cmd3 = [m for m in out.messages if out.topic_of(m) == "corral/rb/agent/3/cmd"]
    assert [m.log_time for m in cmd3] == [round(k * sc.run.control_period_s * 1e9) for k in range(20)]
    assert Codec().decode(tick[3].data, TickMsg).q[0][0] == 13.0
    assert out.metadata["corral.bus"]["message_encoding"] == "msgpack"
    assert out.metadata["corral.bus"]["decimate"] == "none"
    # frames for replay: every 10th tick
    frames = frames_from_bus(out, sc, every=10)
    assert [round(f["t"], 6) for f in frames] == [0.0, round(10 * sc.run.control_period_s, 6)]
    f = frames[1]
    assert f["mode"][0] and not f["mode"][1:].any()
    np.testing.assert_allclose(f["s"], 10.0)
    np.testing.assert_allclose(f["q"], 20.0)
    np.testing.assert_allclose(f["target"], 60.0)  # every leader at (60, 60)


def test_recorder_node_process(tmp_path: Path) -> None:
    """``python -m corral.record.bus_recorder`` as its own process: alive token, SIGTERM, complete file."""
    import shutil
    import signal
    import subprocess

    sc = load_scenario(ROOT / "scenarios" / "paper.toml")
    shutil.copyfile(ROOT / "scenarios" / "paper.toml", tmp_path / "scenario.toml")
    port = free_port()
    a = open_session(BusConf(listen=(f"tcp/127.0.0.1:{port}",)))
    proc = subprocess.Popen(recorder_command("rn", tmp_path, f"tcp/127.0.0.1:{port}", "WARNING"), cwd=ROOT)
    try:
        deadline, alive = time.time() + 30, False
        while not alive and time.time() < deadline:
            alive = any(r.ok is not None for r in a.liveliness().get("corral/rn/alive/recorder", timeout=1.0))
            time.sleep(0.1)
        assert alive, "recorder never declared corral/rn/alive/recorder"
        pub = a.declare_publisher("corral/rn/world/tick")
        m = len(sc.follower)
        for k in range(30):
            pub.put(encode(TickMsg(hdr=header("world", 0, k, time.time()), t_s=k * 0.01, q=[[0.0, 0.0]] * m,
                                   dq=[[0.0, 0.0]] * m, ob_p=[], ob_v=[], ob_a=[])))
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
        a.close()
    out = read_mcap(tmp_path / "recording.mcap")
    assert out.complete
    # the default decimation applies: world/tick keeps the even ticks, and says so
    (n,) = [n for expr, n in parse_decimate(DEFAULT_DECIMATE) if expr == "world/tick"]
    assert n > 1
    tick_ch = next(c for c in out.channels.values() if c.topic == "corral/rn/world/tick")
    assert tick_ch.metadata["decimate"] == str(n)
    seqs = [Codec().decode(m.data, TickMsg).hdr.seq for m in out.messages if m.channel_id == tick_ch.id]
    assert seqs == list(range(0, 30, n))
    bus = out.metadata["corral.bus"]
    assert bus["decimate"] == ",".join(DEFAULT_DECIMATE)
    assert int(bus[f"decimated[world/tick={n}]"]) == 30 - len(seqs)
    assert out.counts()["corral/rn/meta/scenario"] == 1


def test_recorder_command_passes_decimation_and_rejects_bad_rules(tmp_path: Path) -> None:
    import subprocess
    import sys

    argv = recorder_command("rn", tmp_path, "tcp/127.0.0.1:1", "WARNING", decimate=["none"])
    assert argv[argv.index("--decimate") + 1] == "none"
    assert "--decimate" not in recorder_command("rn", tmp_path, "tcp/127.0.0.1:1")
    assert parse_decimate(["none"]) == []
    assert parse_decimate(["agent/*/state=10,world/tick=2", "ctl/**=3"]) == [
        ("agent/*/state", 10), ("world/tick", 2), ("ctl/**", 3)]
    for bad in ("agent/*/state", "agent/*/state=0", "=3", "world/tick=x"):
        with pytest.raises(ValueError, match="--decimate"):
            parse_decimate([bad])
    proc = subprocess.run([sys.executable, "-m", "corral.record.bus_recorder", "--run", "rn", "--out", str(tmp_path),
                           "--dt", "0.02", "--decimate", "world/tick=0"], cwd=ROOT, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "bus_recorder: --decimate 'world/tick=0': expected KEY=N with a key expression and an integer N >= 1"]


def test_decimation_keeps_aligned_ticks_and_counts_the_rest(tmp_path: Path) -> None:
    sc = load_scenario(ROOT / "scenarios" / "paper.toml")
    port = free_port()
    a = open_session(BusConf(listen=(f"tcp/127.0.0.1:{port}",)))
    b = open_session(BusConf(listen=(), connect=(f"tcp/127.0.0.1:{port}",)))
    n_ticks = 23
    rules = [("agent/*/cmd", 5), ("world/**", 2), ("agent/1/cmd", 7)]  # the first matching rule wins
    try:
        rec = BusRecorder(a, "rb", tmp_path, sc.run.control_period_s, sc, decimate=rules)
        time.sleep(0.5)
        msgs = _messages(sc, n_ticks)
        for key, msg in msgs:
            b.put(key, encode(msg))
        b.put("corral/rb/ctl/world", encode(CtlMsg(hdr=header("world", 0, 3, time.time()), what="stop")))
        deadline = time.time() + 10
        while rec.received < len(msgs) + 1 and time.time() < deadline:
            rec.poll()
            time.sleep(0.05)
        assert rec.received == len(msgs) + 1
        stats = rec.close()
    finally:
        b.close()
        a.close()
    assert rec.stop_seen.is_set()
    out = read_mcap(tmp_path / "recording.mcap")
    seqs: dict[str, list[int]] = {}
    for m in out.messages:
        if out.topic_of(m) != "corral/rb/meta/scenario":
            seqs.setdefault(out.topic_of(m), []).append(Codec().decode(m.data).hdr.seq)
    m_f, m_l = len(sc.follower_ids), len(sc.leader_ids)
    for fid in sc.follower_ids:
        assert seqs[f"corral/rb/agent/{fid}/cmd"] == list(range(0, n_ticks, 5))
    assert seqs["corral/rb/world/tick"] == list(range(0, n_ticks, 2))
    for lid in sc.leader_ids:  # no rule: every message
        assert seqs[f"corral/rb/leader/{lid}/state"] == list(range(n_ticks))
    assert seqs["corral/rb/ctl/world"] == [3]
    chans = {c.topic: c for c in out.channels.values()}
    assert chans["corral/rb/agent/1/cmd"].metadata["decimate"] == "5"
    assert chans["corral/rb/world/tick"].metadata["decimate"] == "2"
    assert "decimate" not in chans[f"corral/rb/leader/{sc.leader_ids[0]}/state"].metadata
    bus = out.metadata["corral.bus"]
    assert bus["decimate"] == "agent/*/cmd=5,world/**=2,agent/1/cmd=7"
    skipped_cmd = m_f * (n_ticks - len(range(0, n_ticks, 5)))
    skipped_tick = n_ticks - len(range(0, n_ticks, 2))
    assert int(bus["decimated[agent/*/cmd=5]"]) == skipped_cmd
    assert int(bus["decimated[world/**=2]"]) == skipped_tick
    assert int(bus["decimated[agent/1/cmd=7]"]) == 0
    assert stats["decimated"] == skipped_cmd + skipped_tick
    assert stats["written"] == 1 + len(msgs) + 1 - skipped_cmd - skipped_tick
    assert stats["dropped"] == 0 and m_l > 0


@pytest.mark.slow
def test_records_a_real_zenoh_run(tmp_path: Path) -> None:
    """The launcher's multi-process run, recorded by its bus-recorder child: the replayed
    frames equal the world's series.  (The launcher starts the recorder itself and it
    alone writes recording.mcap; a second recorder on the same directory would corrupt it.)"""
    import shutil

    from corral import launcher
    from corral.record.frames import scenario_from_recovered

    sc = load_scenario(ROOT / "scenarios" / "paper.toml")
    sc = msgspec.structs.replace(sc, run=msgspec.structs.replace(sc.run, duration_s=2.0))
    shutil.copyfile(ROOT / "scenarios" / "paper.toml", tmp_path / "scenario.toml")
    summary = launcher.launch(sc, launcher.LaunchConf(log_level="WARNING"), str(ROOT / "scenarios" / "paper.toml"),
                              tmp_path, quiet=True, run_id="rz", port=free_port())
    assert summary is not None
    out = read_mcap(tmp_path / "recording.mcap")
    assert out.complete
    steps = summary["steps"]
    assert steps == round(2.0 / sc.run.control_period_s)
    codec = Codec()
    for fid in sc.follower_ids:  # every tick the recorder's (default) decimation keeps, once
        ch = next(c for c in out.channels.values() if c.topic == f"corral/rz/agent/{fid}/cmd")
        n = int(ch.metadata.get("decimate", "1"))
        seqs = [codec.decode(m.data, CmdMsg).hdr.seq for m in out.messages if m.channel_id == ch.id]
        assert sorted(seqs) == list(range(0, steps, n))
    sc2, _ = scenario_from_recovered(out)
    frames = frames_from_bus(out, sc2)
    ts = np.load(tmp_path / "timeseries.npz")
    assert len(frames) == len(ts["t"])
    for k, f in enumerate(frames):
        np.testing.assert_array_equal(f["q"], ts["q"][k])
        np.testing.assert_array_equal(f["s"], ts["s"][k])
        np.testing.assert_allclose(f["err"], ts["err"][k], rtol=0, atol=1e-12)


def _record(a, b, out: Path, sc, msgs) -> None:  # noqa: ANN001
    """Record ``msgs`` put by session ``b`` with a recorder on session ``a`` into ``out``."""
    rec = BusRecorder(a, "rb", out, sc.run.control_period_s, sc)
    time.sleep(0.5)  # subscription routing settles (the launcher waits for the recorder's token instead)
    for key, msg in msgs:
        b.put(key, encode(msg))
    deadline = time.time() + 10
    while rec.received < len(msgs) and time.time() < deadline:
        rec.poll()
        time.sleep(0.05)
    rec.close()


def test_replay_bus_republishes_the_recording(tmp_path: Path) -> None:
    """corral replay --bus: every recorded wire message comes back on its key, decodable by the codec."""
    import threading

    from corral.replay_cli import main as replay_main
    from wire.codec import Codec

    sc = load_scenario(ROOT / "scenarios" / "paper.toml")
    port = free_port()
    a = open_session(BusConf(listen=(f"tcp/127.0.0.1:{port}",)))
    b = open_session(BusConf(listen=(), connect=(f"tcp/127.0.0.1:{port}",)))
    msgs = _messages(sc, 5)
    try:
        _record(a, b, tmp_path, sc, msgs)
    finally:
        b.close()
    got: list[tuple[str, object]] = []
    lock = threading.Lock()
    codec = Codec()

    def on_sample(sample) -> None:
        with lock:
            got.append((str(sample.key_expr), codec.decode(sample.payload.to_bytes())))

    sub = a.declare_subscriber("corral/rb/**", on_sample)
    try:
        time.sleep(0.3)
        assert replay_main([str(tmp_path / "recording.mcap"), "--bus", "--speed", "50",
                            "--connect", f"tcp/127.0.0.1:{port}"]) == 0
        deadline = time.time() + 10
        while len(got) < len(msgs) and time.time() < deadline:
            time.sleep(0.05)
    finally:
        sub.undeclare()
        a.close()
    assert len(got) == len(msgs)
    assert sorted((k, encode(m)) for k, m in got) == sorted((k, encode(m)) for k, m in msgs)


def test_rerun_loads_the_bus_recording(tmp_path: Path) -> None:
    """Rerun's MCAP loader (``rerun.chunk.McapReader``, the loader of the viewer and of
    ``rerun mcap convert``) reads every recorded message, with its channel's schema."""
    import subprocess
    import sys

    import rerun.chunk as rchunk

    sc = load_scenario(ROOT / "scenarios" / "paper.toml")
    port = free_port()
    a = open_session(BusConf(listen=(f"tcp/127.0.0.1:{port}",)))
    b = open_session(BusConf(listen=(), connect=(f"tcp/127.0.0.1:{port}",)))
    msgs = _messages(sc, 6)
    try:
        _record(a, b, tmp_path, sc, msgs)
    finally:
        b.close()
        a.close()
    path = tmp_path / "recording.mcap"
    reader = rchunk.McapReader(path, timeline_type="duration_ns")
    info = reader.info()
    assert info.message_count == len(msgs) + 1
    encodings = {c.topic: (c.message_encoding, c.schema.name, c.schema.encoding) for c in info.channels}
    assert encodings["corral/rb/world/tick"] == ("msgpack", "corral.wire.TickMsg", "jsonschema")
    blobs: dict[str, list[bytes]] = {}
    schemas: dict[str, tuple[str, str, dict]] = {}
    for chunk in reader.stream():
        topic = chunk.entity_path.lstrip("/")
        batch = chunk.to_record_batch()
        names = batch.schema.names
        if "McapMessage:data" in names:
            blobs.setdefault(topic, []).extend(bytes(v[0]) for v in batch.column("McapMessage:data").to_pylist())
        if "McapSchema:name" in names:
            schemas[topic] = (batch.column("McapSchema:name")[0][0].as_py(),
                              batch.column("McapChannel:message_encoding")[0][0].as_py(),
                              json.loads(bytes(batch.column("McapSchema:data")[0][0].as_py())))
    sent: dict[str, list[bytes]] = {}
    for key, msg in msgs:
        sent.setdefault(key, []).append(encode(msg))
    assert {k: sorted(v) for k, v in blobs.items() if k in sent} == {k: sorted(v) for k, v in sent.items()}
    for key in sent:
        name, enc, js = schemas[key]
        assert name == "corral.wire." + wire_type_for_key(key).__name__ and enc == "msgpack"
        assert set(js["properties"]) == {"kind", *wire_type_for_key(key).__struct_fields__}
    # the CLI converts it too (what `rerun recording.mcap` loads), headless
    rrd = tmp_path / "recording.rrd"
    rerun_cli = Path(sys.executable).parent / "rerun"
    proc = subprocess.run([str(rerun_cli), "mcap", "convert", str(path), "-o", str(rrd), "--timeline-type", "duration"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    in_rrd: dict[str, list[bytes]] = {}
    for chunk in rchunk.RrdReader(rrd).stream():
        batch = chunk.to_record_batch()
        if "McapMessage:data" in batch.schema.names:
            in_rrd.setdefault(chunk.entity_path.lstrip("/"), []).extend(
                bytes(v[0]) for v in batch.column("McapMessage:data").to_pylist())
    assert {k: sorted(v) for k, v in in_rrd.items()} == {k: sorted(v) for k, v in blobs.items()}
