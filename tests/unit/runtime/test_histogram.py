"""runtime.histogram: exact while few samples, within half a bucket of numpy's quantiles after folding."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from runtime.histogram import BUCKET_RATIO, TimingSamples
from runtime.metrics import percentiles


def test_exact_below_the_cap_equals_numpy() -> None:
    rng = np.random.default_rng(3)
    v = rng.integers(0, 10**7, size=500)
    ts = TimingSamples(exact_max=1000)
    ts.extend(v)
    assert ts.exact and len(ts) == 500
    assert percentiles(ts) == percentiles(v)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**16), n=st.integers(2, 3000), cap=st.integers(1, 700),
       scale=st.sampled_from([10.0, 1e4, 1e7, 1e10]))
def test_folded_quantiles_are_within_half_a_bucket(seed: int, n: int, cap: int, scale: float) -> None:
    rng = np.random.default_rng(seed)
    v = (rng.lognormal(0.0, 1.5, size=n) * scale).astype(np.int64)
    ts = TimingSamples(exact_max=cap)
    for x in v:
        ts.append(int(x))
    assert len(ts) == n
    lo, hi = ts.min_max()
    assert (lo, hi) == (float(v.min()), float(v.max()))
    srt = np.sort(v)
    tol = np.sqrt(BUCKET_RATIO)
    for q in (0.01, 0.5, 0.9, 0.99, 1.0):
        got = float(ts.quantiles([q])[0])
        if ts.exact:  # never folded (n < cap): numpy's interpolated percentile
            assert got == float(np.percentile(v.astype(float), 100 * q))
            continue
        exact = float(srt[min(max(int(np.ceil(q * n)), 1), n) - 1])  # the rank-ceil(qn) sample
        if exact < 1:
            assert got <= 1.0
        else:
            assert exact / tol - 1e-9 <= got <= exact * tol + 1e-9, (q, got, exact)


def test_memory_is_bounded() -> None:
    ts = TimingSamples(exact_max=100)
    for x in range(10_000):
        ts.append(x)
    assert len(ts._buf) < 100 and not ts.exact and len(ts) == 10_000
    with pytest.raises(ValueError):
        ts.values()
