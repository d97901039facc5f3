"""corral replay: a recording (complete or cut off) becomes a Rerun recording again."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import rerun  # noqa: F401  (a declared dependency)
from rerun.chunk import RrdReader  # noqa: E402

from corral.record.frames import McapFrameSink  # noqa: E402
from corral.replay_cli import main as replay_main  # noqa: E402
from wire.scenario import load_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    sc = load_scenario(ROOT / "scenarios" / "paper.toml")
    d = tmp_path_factory.mktemp("rec")
    rng = np.random.default_rng(3)
    m, nb = len(sc.follower), len(sc.obstacle) + len(sc.constraint)
    sink = McapFrameSink(sc, d, "rid", chunk_size=8192)
    for k in range(60):
        sink.frame({"t": 0.1 * k, "q": rng.normal(size=(m, 2)), "dq": np.zeros((m, 2)), "target": np.zeros((m, 2)),
                    "leaders": rng.normal(size=(4, 2)), "obstacles": rng.normal(size=(len(sc.obstacle), 2)),
                    "s": rng.uniform(1, 5, size=(m, nb)), "err": np.full(m, float(k)), "tau": np.zeros((m, 2)),
                    "mode": np.zeros(m, bool), "theta_hat": np.zeros((m, 3)), "delay": np.zeros(len(sc.delay_class))})
    sink.close()
    return d / "recording.mcap"


def _rows(rrd: Path) -> Counter:
    c: Counter = Counter()
    for ch in RrdReader(str(rrd)).stream().to_chunks():
        if not ch.is_static:
            c[ch.entity_path] += ch.num_rows
    return c


def test_replay_writes_rrd_next_to_the_recording(recording: Path, capsys) -> None:
    assert replay_main([str(recording)]) == 0
    rrd = recording.with_suffix(".rrd")
    rows = _rows(rrd)
    assert rows["/world/followers"] == 60 and rows["/metrics/err"] == 60
    assert "/metrics/s_min" in rows and "/world/hull" in rows
    assert "replayed 60 frames" in capsys.readouterr().out


def test_replay_of_a_cut_recording(recording: Path, tmp_path: Path, capsys) -> None:
    data = recording.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    assert replay_main([str(cut), "--out", str(tmp_path / "cut.rrd")]) == 0
    n = _rows(tmp_path / "cut.rrd")["/world/followers"]
    assert 0 < n < 60
    assert "cut off" in capsys.readouterr().out


def test_replay_bus_needs_bus_messages(recording: Path, capsys) -> None:
    assert replay_main([str(recording), "--bus"]) == 2
    assert "no bus messages" in capsys.readouterr().err


def test_replay_missing_file(tmp_path: Path) -> None:
    assert replay_main([str(tmp_path / "nope.mcap")]) == 2
