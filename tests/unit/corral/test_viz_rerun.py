"""The Rerun sink: read DIR/run.rrd back with Rerun's own loader (rerun.chunk.RrdReader)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader  # noqa: E402

from corral.viz import APPLICATION_ID, TIMELINE, RerunSink, open_sink, recording_id_for  # noqa: E402
from corral.viz.geometry import circle, clip_halfplane_boundary, convex_hull, workspace_bounds  # noqa: E402
from corral.viz.rerun_sink import barrier_labels  # noqa: E402
from wire.scenario import load_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parents[3]
SCENARIO = ROOT / "scenarios" / "paper.toml"


@pytest.fixture(scope="module")
def sc():
    return load_scenario(SCENARIO)


def synthetic_frames(sc, n: int = 40, seed: int = 0) -> list[dict]:
    """Frames with the shapes of the paper scenario; the error of follower i is i + t."""
    rng = np.random.default_rng(seed)
    m, nl, no, nb, nc = len(sc.follower), len(sc.leader), len(sc.obstacle), len(barrier_labels(sc)), len(sc.delay_class)
    out = []
    for k in range(n):
        t = 0.1 * k
        q = 60 + rng.normal(size=(m, 2))
        s = rng.uniform(1, 100, size=(m, nb))
        if k == n // 2:
            s[0, 0] = -1.0  # one violation event
        out.append({
            "t": t, "q": q, "dq": rng.normal(size=(m, 2)), "target": q + 0.1,
            "leaders": 60 + 10 * np.array([[-1, 1], [1, 1], [1, -1], [-1, -1]], float)[:nl],
            "obstacles": np.column_stack([np.arange(no) * 10.0 + t * (np.arange(no) % 2), np.full(no, 50.0)]),
            "s": s, "err": np.arange(m, dtype=float) + t, "tau": rng.normal(size=(m, 2)),
            "mode": (np.arange(m) + k) % 7 == 0, "theta_hat": np.ones((m, 3)), "delay": np.full(nc, 0.1 + t),
        })
    return out


def read_rrd(path: Path) -> tuple[list, dict[str, list]]:
    reader = RrdReader(str(path))
    chunks = defaultdict(list)
    for c in reader.stream().to_chunks():
        chunks[c.entity_path].append(c)
    return reader, chunks


def rows(chunks, entity: str, temporal: bool = True) -> int:
    return sum(c.num_rows for c in chunks[entity] if c.is_static != temporal)


def test_recording_id_is_shared_per_run_dir(tmp_path: Path) -> None:
    a = recording_id_for(tmp_path / "run1")
    assert a == recording_id_for(tmp_path / "x" / ".." / "run1")
    assert a != recording_id_for(tmp_path / "run2")


def test_rrd_holds_entities_timeline_and_blueprint(sc, tmp_path: Path) -> None:
    frames = synthetic_frames(sc)
    sink = RerunSink(sc, tmp_path)
    for f in frames:
        sink.frame(f)
    sink.close()
    assert sink.dropped == 0 and sink.frames_logged == len(frames)
    reader, chunks = read_rrd(tmp_path / "run.rrd")
    recs = reader.recordings()
    assert [(r.application_id, r.recording_id) for r in recs] == [(APPLICATION_ID, recording_id_for(tmp_path))]
    assert reader.blueprints(), "the default blueprint is stored in run.rrd"
    origins = set()
    for c in reader.stream(store=reader.blueprints()[0]).to_chunks():
        rb = c.to_record_batch()
        if "ViewBlueprint:space_origin" in rb.schema.names:
            origins.update(o for row in rb.column("ViewBlueprint:space_origin").to_pylist() for o in row)
    expected_views = {"/world", "/metrics/err", "/metrics/s_min", "/metrics/qp", "/metrics/delay", "/metrics/tau_norm",
                      "/events"}
    expected_views |= {"/metrics/s/" + "".join(ch if ch.isalnum() or ch in "_-" else "_" for ch in n)
                       for n in barrier_labels(sc)}
    assert origins == expected_views
    n = len(frames)
    for ent in ("/world/followers", "/world/targets", "/world/leaders", "/world/hull", "/metrics/err",
                "/metrics/s_min", "/metrics/qp/active", "/metrics/qp/active_count", "/metrics/qp/fallbacks",
                "/metrics/delay", "/metrics/tau_norm"):
        assert rows(chunks, ent) == n, ent
    for name in barrier_labels(sc):
        ent = "/metrics/s/" + "".join(ch if ch.isalnum() or ch in "_-" else "_" for ch in name)
        assert rows(chunks, ent) == n, ent
    # static: constraints (two half-planes clipped to segments), workspace
    assert rows(chunks, "/world/constraints", temporal=False) == 1
    assert rows(chunks, "/world/workspace", temporal=False) == 1
    # obstacles: static ones once, moving ones (odd index) every frame
    assert rows(chunks, "/world/obstacles/ob1") == 1
    assert rows(chunks, "/world/obstacles/ob2/danger") == n
    assert rows(chunks, "/world/trails") >= n // 5 - 1
    assert rows(chunks, "/events") >= 1
    # every temporal chunk is on the simulation timeline only
    for ent, cs in chunks.items():
        for c in cs:
            if not c.is_static:
                assert c.timeline_names == [TIMELINE], (ent, c.timeline_names)
    # values: containment error of follower i is i + t, one series per follower
    got = {}
    for c in chunks["/metrics/err"]:
        if c.is_static:
            continue
        d = c.to_record_batch().to_pydict()
        for tt, v in zip(d[TIMELINE], d["Scalars:scalars"]):
            got[round(tt.total_seconds(), 6)] = v
    assert len(got) == n
    for f in frames:
        np.testing.assert_allclose(got[round(f["t"], 6)], f["err"])
    # follower positions: m points per row, equal to q
    d = next(c for c in chunks["/world/followers"] if not c.is_static).to_record_batch().to_pydict()
    first = np.array(d["Points2D:positions"][0])
    np.testing.assert_allclose(first, frames[0]["q"], rtol=1e-6)


def test_frame_never_blocks_and_counts_drops(sc, tmp_path: Path, monkeypatch) -> None:
    sink = RerunSink(sc, tmp_path, queue_size=4)
    orig = sink._log_frame
    monkeypatch.setattr(sink, "_log_frame", lambda f: (time.sleep(0.05), orig(f)))
    frames = synthetic_frames(sc, n=30)
    t0 = time.perf_counter()
    for f in frames:
        sink.frame(f)
    elapsed = time.perf_counter() - t0
    sink.close()
    assert elapsed < 1.0, f"frame() blocked: {elapsed:.3f} s for 30 frames (blocking would take ~1.3 s)"
    assert sink.dropped > 0
    assert sink.dropped + sink.frames_logged == len(frames)


def test_open_sink_writes_rrd_and_mcap(sc, tmp_path: Path) -> None:
    sink = open_sink(sc, tmp_path, "none", None)
    for f in synthetic_frames(sc, n=12):
        sink.frame(f)
    sink.close()
    assert (tmp_path / "run.rrd").stat().st_size > 1000
    assert (tmp_path / "recording.mcap").stat().st_size > 1000
    stats = (tmp_path / "observability.json").read_text()
    assert '"frames_logged": 12' in stats


@pytest.mark.slow
def test_corral_run_saves_run_rrd(tmp_path: Path) -> None:
    out = tmp_path / "run"
    subprocess.run([sys.executable, "-m", "corral.cli", "run", str(SCENARIO), "--duration", "2", "--out", str(out),
                    "--transport", "inproc", "--quiet", "--uncertified"], check=True, cwd=ROOT, timeout=120)
    reader, chunks = read_rrd(out / "run.rrd")
    assert reader.recordings()[0].recording_id == recording_id_for(out)
    steps = json.loads((out / "summary.json").read_text())["steps"]
    frames = len(range(0, steps, 10))  # a frame every 10 control ticks
    assert frames >= 10
    assert rows(chunks, "/world/followers") == frames
    assert rows(chunks, "/metrics/err") == frames
    assert (out / "recording.mcap").exists()


def test_geometry() -> None:
    hull = convex_hull(np.array([[0, 0], [2, 0], [2, 2], [0, 2], [1, 1], [1, 0.5]]))
    assert len(hull) == 4 and {tuple(p) for p in hull} == {(0, 0), (2, 0), (2, 2), (0, 2)}
    c = circle(np.array([1.0, 2.0]), 3.0)
    np.testing.assert_allclose(np.linalg.norm(c - [1, 2], axis=1), 3.0)
    assert np.allclose(c[0], c[-1])
    seg = clip_halfplane_boundary(np.array([1.0, 1.0]), 184.0, (0, 0, 120, 120))
    assert seg is not None and np.allclose(seg.sum(axis=1), 184.0)
    assert clip_halfplane_boundary(np.array([1.0, 0.0]), 500.0, (0, 0, 120, 120)) is None


def test_workspace_bounds_frames_the_paper(sc) -> None:
    xmin, ymin, xmax, ymax = workspace_bounds(sc)
    assert xmin < 15 < xmax and ymin < 60 < ymax  # follower start
    assert xmax > 106  # the constraint q1 <= 106 is visible
    assert ymin > -40  # ob2 (far below) does not stretch the view


def test_connect_to_a_missing_viewer_still_writes_the_file(sc, tmp_path: Path) -> None:
    t0 = time.perf_counter()
    sink = RerunSink(sc, tmp_path, "connect", "rerun+http://127.0.0.1:9/proxy", close_timeout_s=2.0)
    for f in synthetic_frames(sc, n=10):
        sink.frame(f)
    sink.close()
    assert time.perf_counter() - t0 < 8.0
    _, chunks = read_rrd(tmp_path / "run.rrd")
    assert rows(chunks, "/world/followers") == 10


def test_connect_streams_to_a_live_viewer(sc, tmp_path: Path) -> None:
    """An SDK gRPC server stands in for the viewer: the sink streams to it and still writes the file."""
    import socket

    with socket.socket() as so:
        so.bind(("127.0.0.1", 0))
        port = so.getsockname()[1]
    server = rr.RecordingStream("probe")
    url = server.serve_grpc(grpc_port=port)
    try:
        sink = RerunSink(sc, tmp_path, "connect", url)
        assert sink.live_url == url
        for f in synthetic_frames(sc, n=5):
            sink.frame(f)
        sink.close()
    finally:
        server.disconnect()
    _, chunks = read_rrd(tmp_path / "run.rrd")
    assert rows(chunks, "/world/followers") == 5


def test_frames_with_the_world_nodes_keys(sc, tmp_path: Path) -> None:
    """The Zenoh world node sends t, q, dq, target, leaders, obstacles, s, err, tau, mode only."""
    frames = synthetic_frames(sc, n=8)
    for f in frames:
        del f["theta_hat"], f["delay"]
    sink = RerunSink(sc, tmp_path)
    for f in frames:
        sink.frame(f)
    sink.close()
    assert sink.frames_logged == 8
    _, chunks = read_rrd(tmp_path / "run.rrd")
    assert rows(chunks, "/metrics/err") == 8 and rows(chunks, "/metrics/delay") == 0


@pytest.mark.parametrize("threaded", [False, True])
def test_a_long_run_goes_on_in_segments_of_one_recording(sc, tmp_path: Path, threaded: bool) -> None:
    """segment_s = 1 s over frames at t = 0.0 ... 3.9: four files, each complete and opening on its
    own (blueprint, statics), one recording id, every frame in exactly one of them."""
    frames = synthetic_frames(sc, n=40)
    sink = RerunSink(sc, tmp_path, threaded=threaded, segment_s=1.0)
    for f in frames:
        sink.frame(f)
    sink.close()
    names = [p.name for p in sink.segment_paths]
    assert names == ["run.rrd", "run.1.rrd", "run.2.rrd", "run.3.rrd"]
    total = 0
    for p in sink.segment_paths:
        reader, chunks = read_rrd(p)
        assert [(r.application_id, r.recording_id) for r in reader.recordings()] == [(APPLICATION_ID, recording_id_for(tmp_path))]
        assert reader.blueprints() and rows(chunks, "/world/workspace", temporal=False) >= 1
        n = rows(chunks, "/metrics/err")
        assert n == 10
        total += n
    assert total == len(frames)


def test_without_segments_one_file(sc, tmp_path: Path) -> None:
    sink = RerunSink(sc, tmp_path, threaded=False, segment_s=None)
    for f in synthetic_frames(sc, n=40):
        sink.frame(f)
    sink.close()
    assert sink.segment_paths == [tmp_path / "run.rrd"] and not (tmp_path / "run.1.rrd").exists()
    assert rows(read_rrd(tmp_path / "run.rrd")[1], "/metrics/err") == 40


@pytest.mark.parametrize("lengths", [[], [2], [5, 3, 41], [1, 0, 7, 2] * 5])
def test_strips_arrow_is_reruns_own_conversion(lengths: list[int]) -> None:
    """The sink's one-buffer strips equal what rerun builds strip by strip (type and every value)."""
    from corral.viz.rerun_sink import strips_arrow

    rng = np.random.default_rng(len(lengths))
    strips = [rng.normal(scale=50.0, size=(n, 2)) for n in lengths]
    ours = rr.components.LineStrip2DBatch(strips_arrow(strips, rr)).as_arrow_array()
    theirs = rr.components.LineStrip2DBatch(strips).as_arrow_array() if strips else \
        rr.components.LineStrip2DBatch([]).as_arrow_array()
    assert ours.type == theirs.type
    assert ours.to_pylist() == theirs.to_pylist()
