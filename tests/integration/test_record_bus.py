"""The bus recorder: a Zenoh subscriber on corral/<run>/** writing one channel per key."""

from __future__ import annotations

import time
from pathlib import Path

import msgspec
import numpy as np
import pytest

import zenoh
from corral.record.bus_recorder import BusRecorder, frames_from_bus, recorder_command, wire_type_for_key  # noqa: E402
from corral.record.recover import read_mcap  # noqa: E402
from corral.runtime.bus import BusConf, free_port, open_session  # noqa: E402
from wire.codec import encode, header  # noqa: E402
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
        assert out.schemas[ch.schema_id].name == "corral.wire." + wire_type_for_key(key).__name__
    tick = [m for m in out.messages if out.topic_of(m) == "corral/rb/world/tick"]
    assert [m.log_time for m in tick] == [round(k * sc.run.control_period_s * 1e9) for k in range(20)]
    assert msgspec.json.decode(tick[3].data, type=TickMsg).q[0][0] == 13.0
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
    assert out.counts()["corral/rn/world/tick"] == 30
    assert out.counts()["corral/rn/meta/scenario"] == 1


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
    counts = out.counts()
    for fid in sc.follower_ids:
        assert counts[f"corral/rz/agent/{fid}/cmd"] == summary["steps"] == round(2.0 / sc.run.control_period_s)
    sc2, _ = scenario_from_recovered(out)
    frames = frames_from_bus(out, sc2)
    ts = np.load(tmp_path / "timeseries.npz")
    assert len(frames) == len(ts["t"])
    for k, f in enumerate(frames):
        np.testing.assert_array_equal(f["q"], ts["q"][k])
        np.testing.assert_array_equal(f["s"], ts["s"][k])
        np.testing.assert_allclose(f["err"], ts["err"][k], rtol=0, atol=1e-12)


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
        rec = BusRecorder(a, "rb", tmp_path, sc.run.control_period_s, sc)
        time.sleep(0.5)
        for key, msg in msgs:
            b.put(key, encode(msg))
        deadline = time.time() + 10
        while rec.received < len(msgs) and time.time() < deadline:
            time.sleep(0.05)
        rec.close()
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
