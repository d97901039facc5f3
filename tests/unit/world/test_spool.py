"""world.spool: frames spooled to disk in chunks read back equal to the in-memory arrays, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from world.spool import FrameSpool

KEYS = ["t", "q", "mode", "delay"]


def frames(n: int, m: int, seed: int) -> list[dict]:
    rng = np.random.default_rng(seed)
    return [{"t": 0.02 * k, "q": rng.normal(size=(m, 2)), "mode": list(rng.random(m) > 0.5),
             "delay": [float(x) for x in rng.random(3)]} for k in range(n)]


@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 40), chunk=st.integers(1, 9), m=st.integers(1, 4), seed=st.integers(0, 2**16))
def test_spooled_frames_equal_the_in_memory_ones(tmp_path_factory, n: int, chunk: int, m: int, seed: int) -> None:
    fs = frames(n, m, seed)
    mem = FrameSpool(KEYS)
    disk = FrameSpool(KEYS, tmp_path_factory.mktemp("spool") / ".frames", chunk=chunk)
    for f in fs:
        mem.append(f)
        disk.append(f)
    a, b = mem.arrays(), disk.arrays()
    assert len(disk) == len(mem) == n
    for key in KEYS:
        ref = np.asarray([f[key] for f in fs])  # independent: one asarray over every frame
        assert a[key].dtype == b[key].dtype == ref.dtype
        assert a[key].tobytes() == b[key].tobytes() == ref.tobytes(), key


def test_memory_holds_one_chunk_and_the_files_hold_the_rest(tmp_path) -> None:
    spool = FrameSpool(KEYS, tmp_path / "s", chunk=4)
    for f in frames(10, 3, 1):
        spool.append(f)
    assert len(spool._mem["q"]) == 2  # 10 = 2 chunks on disk + 2 in memory
    assert (tmp_path / "s" / "q.bin").stat().st_size == 8 * 3 * 2 * 8
    spool.remove()
    assert not (tmp_path / "s").exists()


def test_a_frame_that_changes_shape_is_refused(tmp_path) -> None:
    spool = FrameSpool(["q"], tmp_path / "s", chunk=1)
    spool.append({"q": np.zeros((2, 2))})
    with pytest.raises(ValueError, match="'q'"):
        spool.append({"q": np.zeros((3, 2))})


def test_empty_spool_has_no_arrays(tmp_path) -> None:
    assert FrameSpool(KEYS, tmp_path / "s").arrays() == {}
