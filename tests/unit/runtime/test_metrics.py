"""runtime.metrics: the pair distances of summary.json against a direct computation."""

from __future__ import annotations

import itertools

import numpy as np

from runtime.metrics import Metrics


def test_min_pair_distance_and_pair_violations() -> None:
    rng = np.random.default_rng(5)
    ids = [3, 5, 8, 9]
    m = Metrics(ids, ["c1"], 0.02, pair_distance=1.0)
    closest = np.inf
    bad: set[tuple[int, int]] = set()
    for k in range(50):
        q = rng.uniform(0.0, 4.0, size=(4, 2))
        m.observe(k * 0.02, np.ones((4, 1)), np.zeros(4), ["nominal"] * 4, np.zeros((4, 2)), q)
        for i, j in itertools.combinations(range(4), 2):
            d = float(np.hypot(*(q[i] - q[j])))
            closest = min(closest, d)
            if d < 1.0:
                bad.add((i, j))
    s = m.summary()
    assert abs(s["min_pair_distance"] - closest) < 1e-12
    assert s["pair_violations"] == len(bad) > 0
    assert sorted(s["violating_follower_pairs"]) == sorted(f"{ids[i]}:{ids[j]}" for i, j in bad)
    # without an agent radius there is no pair check, only the distance
    off = Metrics(ids, ["c1"], 0.02)
    off.observe(0.0, np.ones((4, 1)), np.zeros(4), ["nominal"] * 4, np.zeros((4, 2)), np.zeros((4, 2)))
    assert off.summary()["pair_violations"] is None and off.summary()["min_pair_distance"] == 0.0
