"""The haven map: a cell with last-covered < t is never covered after t (brute force over the paths)."""

from __future__ import annotations

import numpy as np

from agent.safety.environment import Environment
from agent.safety.havens import build_haven_map
from corral.generate import generate_toml
from wire.scenario import loads_scenario

from conftest import MARGIN


def _points_of(hm, i: int, j: int, n: int = 5) -> np.ndarray:
    """A grid of n x n points over the closed cell (corners included)."""
    lo, hi = hm.cell_box(i, j)
    xs = np.linspace(lo[0], hi[0], n)
    ys = np.linspace(lo[1], hi[1], n)
    return np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)


def _worst_after(env: Environment, hm, cells: list[tuple[int, int]], dt: float = 0.02) -> float:
    """Smallest clearance minus margin over every point of the cells and every time after their last cover."""
    t_end = env.duration_s + 30.0
    worst = np.inf
    for i, j in cells:
        t0 = max(float(hm.last[i, j]), 0.0)
        ts = np.arange(t0 + 1e-9, t_end, dt)
        if ts.size == 0:
            continue
        pts = _points_of(hm, i, j)
        cen = env.positions(ts)  # (n, no, 2)
        dist = np.linalg.norm(pts[None, :, None, :] - cen[:, None, :, :], axis=3) - env.radii[None, None, :]
        worst = min(worst, float(dist.min()) - MARGIN)
        half = env.con_b[None, :] - pts @ env.con_a.T
        if half.size:
            worst = min(worst, float(half.min()) - MARGIN)
    return worst


def _boundary_cells(hm, rng: np.random.Generator, n: int) -> list[tuple[int, int]]:
    """Haven cells (finite last-covered time) chosen at random: the moving discs' trails."""
    ii, jj = np.nonzero(np.isfinite(hm.last))
    pick = rng.choice(ii.size, size=min(n, ii.size), replace=False)
    return [(int(ii[k]), int(jj[k])) for k in sorted(pick)]


def test_invariance_on_generated_movers() -> None:
    # gen 3: three movers and two static discs; the trails' cells are the hard case
    env = Environment.from_scenario(loads_scenario(generate_toml(3), "gen3"))
    hm = build_haven_map(env, margin=MARGIN, cell=0.5)
    cells = _boundary_cells(hm, np.random.default_rng(7), 150)
    assert len(cells) == 150
    assert _worst_after(env, hm, cells) >= 0.0


def test_invariance_on_paper_trails(paper_env, paper_havens) -> None:
    hm = paper_havens
    cells = _boundary_cells(hm, np.random.default_rng(3), 25)
    assert _worst_after(paper_env, hm, cells, dt=0.1) >= 0.0


def test_never_covered_cells_are_free_forever(paper_env, paper_havens) -> None:
    hm = paper_havens
    ii, jj = np.nonzero(hm.last == -np.inf)
    rng = np.random.default_rng(1)
    pick = rng.choice(ii.size, size=40, replace=False)
    cells = [(int(ii[k]), int(jj[k])) for k in pick]
    assert _worst_after(paper_env, hm, cells, dt=0.5) >= 0.0


def test_forbidden_cells(paper_env, paper_havens) -> None:
    hm = paper_havens
    # a cell right at the wall q1 <= 106 - margin, and the centre of ob3 (static): +inf
    assert not hm.is_haven(np.array([106.0 - MARGIN + 0.01, 60.0]), 1e9)
    assert not hm.is_haven(np.array([81.0, 94.5]), 1e9)
    assert hm.is_haven(np.array([45.0, 70.0]), 0.0)
    assert not hm.is_haven(np.array([60.0, 60.0]), 0.0)  # ob4 starts there and leaves
    assert hm.is_haven(np.array([60.0, 60.0]), 120.0)
    assert not hm.is_haven(np.array([1e6, 0.0]), 0.0)  # outside the grid: unknown, not a haven


def test_nearest_haven_is_the_brute_force_nearest(paper_havens) -> None:
    hm = paper_havens
    p, t = np.array([23.5, 76.5]), 10.0  # the centre of ob1: the nearest haven is just outside it
    i, j = hm.nearest_haven(p, t, radius=8.0)
    assert hm.last[i, j] < t
    nx, ny = hm.shape
    cx = hm.lo[0] + hm.cell * (np.arange(nx) + 0.5)
    cy = hm.lo[1] + hm.cell * (np.arange(ny) + 0.5)
    d2 = (cx[:, None] - p[0]) ** 2 + (cy[None, :] - p[1]) ** 2
    d2[~(hm.last < t)] = np.inf
    assert np.sqrt(d2.min()) == np.linalg.norm(hm.centre(i, j) - p)
    assert np.linalg.norm(hm.centre(i, j) - p) > 4.0 + MARGIN
