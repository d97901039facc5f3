"""The haven map: per grid cell, the last time any inflated barrier covers it.

A point of the plane is *covered* at time ``t`` by disc ``k`` when ``|x - p_k(t)| < R_k + m``
(``m`` = the margin, the tube radius plus extra) and by half-plane ``j`` when
``a_j . x > b_j - m``.  :class:`HavenMap` stores for every square cell ``C`` of a grid a time
``last[C]`` such that **no point of C is covered at any time t > last[C]** of
``[0, duration_s + tail_s]``:

* ``+inf`` when a half-plane covers some point of the cell, or a static disc does;
* ``-inf`` when nothing ever covers it;
* else ``t_j + dt/2`` for the latest time sample ``t_j`` at which the test below fires.

Soundness of the moving-disc test.  The time samples ``t_j = j dt`` cover the run by the
intervals ``[t_j - dt/2, t_j + dt/2]``.  Within one interval the centre stays within
``speed_k dt/2`` of ``p_k(t_j)`` (``speed_k`` is the environment's rigorous speed bound), and
every point of the cell lies within its half-diagonal ``hd`` of the cell's centre ``c``.  So if
some point of C is covered at some time of the interval, then
``|c - p_k(t_j)| < R_k + m + hd + speed_k dt/2``, the test; its contrapositive is the claim.

A plan that ends at rest at a point of a cell with ``last < t_end`` therefore stays clear of
every inflated barrier forever after ``t_end`` (:meth:`HavenMap.is_haven`): the terminal set of
the committed-plan recursion.

The map is built once per scenario: each time sample only touches the cells in the bounding
square of its disc, so the cost is (samples x cells per disc), vectorised per obstacle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .environment import Environment

__all__ = ["HavenMap", "build_haven_map"]


@dataclass(frozen=True, eq=False)
class HavenMap:
    """Last-covered time of every cell of a grid (see the module docstring).

    Attributes
    ----------
    lo : ndarray (2,)
        Lower-left corner of the grid.
    cell : float
        Cell side.
    last : ndarray (nx, ny)
        Last time any inflated barrier covers the cell (``-inf`` never, ``+inf`` forever).
    margin : float
        The inflation ``m`` the map was built for.
    """

    lo: np.ndarray
    cell: float
    last: np.ndarray
    margin: float

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.last.shape[0]), int(self.last.shape[1]))

    def cell_of(self, p: np.ndarray) -> tuple[int, int] | None:
        """Grid index of the cell holding ``p``, None outside the grid."""
        ij = np.floor((np.asarray(p, dtype=float) - self.lo) / self.cell)
        if not np.all(np.isfinite(ij)):
            return None
        i, j = int(ij[0]), int(ij[1])
        nx, ny = self.shape
        if 0 <= i < nx and 0 <= j < ny:
            return i, j
        return None

    def centre(self, i: int, j: int) -> np.ndarray:
        """Centre of cell (i, j)."""
        return self.lo + self.cell * (np.array([i, j], dtype=float) + 0.5)

    def cell_box(self, i: int, j: int, shrink: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Corners (lo, hi) of cell (i, j), shrunk by ``shrink`` on every side."""
        lo = self.lo + self.cell * np.array([i, j], dtype=float)
        return lo + shrink, lo + self.cell - shrink

    def is_haven(self, p: np.ndarray, t: float) -> bool:
        """True when a point resting at ``p`` from time ``t`` on is never covered again.

        Points outside the grid are not havens (the map knows nothing there).
        """
        ij = self.cell_of(p)
        return ij is not None and bool(self.last[ij] < t)

    def nearest_haven(self, p: np.ndarray, t: float, radius: float = 5.0) -> tuple[int, int] | None:
        """The haven cell from time ``t`` on whose centre is nearest to ``p`` within ``radius``.

        Ties go to the lower flat index (deterministic).  None when there is no such cell in
        the window.
        """
        p = np.asarray(p, dtype=float)
        nx, ny = self.shape
        c = (p - self.lo) / self.cell
        r = radius / self.cell
        i0, i1 = max(int(math.floor(c[0] - r)), 0), min(int(math.ceil(c[0] + r)) + 1, nx)
        j0, j1 = max(int(math.floor(c[1] - r)), 0), min(int(math.ceil(c[1] + r)) + 1, ny)
        if i0 >= i1 or j0 >= j1:
            return None
        win = self.last[i0:i1, j0:j1]
        xs = self.lo[0] + self.cell * (np.arange(i0, i1) + 0.5) - p[0]
        ys = self.lo[1] + self.cell * (np.arange(j0, j1) + 0.5) - p[1]
        d2 = xs[:, None] ** 2 + ys[None, :] ** 2
        d2 = np.where((win < t) & (d2 <= radius * radius), d2, np.inf)
        k = int(np.argmin(d2))
        if not math.isfinite(float(d2.flat[k])):
            return None
        a, b = divmod(k, j1 - j0)
        return i0 + a, j0 + b

    def haven_share(self, t: float) -> float:
        """Share of the grid's cells that are havens from ``t`` on."""
        return float(np.mean(self.last < t))


def _step_for(env: Environment, cell: float) -> float:
    """Time step of the coverage samples: the centre moves at most a quarter cell per step."""
    vmax = float(env.speed.max()) if env.n_obstacles else 0.0
    return min(max(cell / (2.0 * vmax), 0.05), 5.0) if vmax > 0.0 else 5.0


def build_haven_map(env: Environment, margin: float, cell: float = 0.5, pad: float = 5.0,
                    tail_s: float = 30.0) -> HavenMap:
    """Build the haven map of an environment (module docstring).

    Parameters
    ----------
    env : Environment
        The scenario's discs and half-planes.
    margin : float
        Inflation ``m`` of every barrier (tube radius plus extra).
    cell : float
        Cell side (0.25 to 0.5 units suits the paper's geometry).
    pad : float
        Padding of the region of interest (:meth:`Environment.region`).
    tail_s : float
        Coverage is computed over ``[0, duration_s + tail_s]``.
    """
    lo, hi = env.region(pad)
    n = np.maximum(np.ceil((hi - lo) / cell).astype(int), 1)
    nx, ny = int(n[0]), int(n[1])
    last = np.full((nx, ny), -np.inf)
    hd = cell * math.sqrt(2.0) / 2.0
    cx = lo[0] + cell * (np.arange(nx) + 0.5)
    cy = lo[1] + cell * (np.arange(ny) + 0.5)
    # half-planes: a cell is forbidden forever if its worst corner violates a . q <= b - m
    for a, b in zip(env.con_a, env.con_b):
        worst = (a[0] * cx)[:, None] + (a[1] * cy)[None, :] + 0.5 * cell * (abs(a[0]) + abs(a[1]))
        last[worst > b - margin] = np.inf
    dt = _step_for(env, cell)
    t_end = env.duration_s + tail_s
    ts = np.arange(0.0, t_end + dt, dt)
    flat = last.reshape(-1)
    for k in range(env.n_obstacles):
        if env.static[k]:
            p = env.table[0, k]
            reach = env.radii[k] + margin + hd
            d2 = (cx - p[0])[:, None] ** 2 + (cy - p[1])[None, :] ** 2
            last[d2 < reach * reach] = np.inf
            continue
        reach = env.radii[k] + margin + hd + env.speed[k] * dt / 2.0
        p = np.stack([e.jet_array(ts)[0] for e in env.paths[k]], axis=1)  # (n, 2)
        w = int(math.ceil(reach / cell)) + 1
        # the bounding square of the disc at each sample: cells (i0 + a, j0 + b), 0 <= a, b < 2w + 1
        i0 = np.floor((p[:, 0] - lo[0]) / cell).astype(np.int64) - w
        j0 = np.floor((p[:, 1] - lo[1]) / cell).astype(np.int64) - w
        off = np.arange(2 * w + 1)
        ii = i0[:, None, None] + off[None, :, None]
        jj = j0[:, None, None] + off[None, None, :]
        inside = (ii >= 0) & (ii < nx) & (jj >= 0) & (jj < ny)
        dx = lo[0] + cell * (ii + 0.5) - p[:, 0, None, None]
        dy = lo[1] + cell * (jj + 0.5) - p[:, 1, None, None]
        hit = inside & (dx * dx + dy * dy < reach * reach)
        tt = np.broadcast_to((ts + dt / 2.0)[:, None, None], hit.shape)
        np.maximum.at(flat, (ii * ny + jj)[hit], tt[hit])
    return HavenMap(lo=lo, cell=float(cell), last=last, margin=float(margin))
