"""Paths given by expressions in t (leaders, obstacles), tabulated on the control grid.

Pure and shared: the world integrates against them, the leaders process publishes
them, an agent warms its filter up with them; every transport tabulates the same
blocks, so the numbers are the same everywhere.
"""

from __future__ import annotations

import numpy as np

from .expr import Expr

__all__ = ["PathSet"]


class PathSet:
    """Positions given by expressions in t, one row per body.

    Paths are tabulated on the control grid t_k = k dt in blocks of ``BLOCK``
    ticks (vectorised jets), so a tick costs a table lookup.  Every transport
    tabulates the same blocks, so the numbers are the same everywhere.
    """

    BLOCK = 2048

    def __init__(self, positions: list[list[str]], dof: int, dt: float) -> None:
        self.exprs = [[Expr(text) for text in row] for row in positions]
        self.n = len(self.exprs)
        self.dof = dof
        self.dt = dt
        self._block = -1
        self._table = np.zeros((self.BLOCK, 3, self.n, dof))

    def _fill(self, block: int) -> None:
        ts = (block * self.BLOCK + np.arange(self.BLOCK)) * self.dt
        for i, row in enumerate(self.exprs):
            for j, e in enumerate(row):
                self._table[:, :, i, j] = e.jet_array(ts).T
        self._block = block

    def at_tick(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p, v, a) at t = k dt, each (n, d)."""
        block, row = divmod(k, self.BLOCK)
        if block != self._block:
            self._fill(block)
        # copies: callers keep these (e.g. in messages still in flight) past the next refill
        out = self._table[row].copy()
        return out[0], out[1], out[2]

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p, v, a) at an arbitrary time (scalar jets), each (n, d)."""
        out = np.zeros((3, self.n, self.dof))
        for i, row in enumerate(self.exprs):
            for j, e in enumerate(row):
                out[:, i, j] = e.jet(t)
        return out[0], out[1], out[2]
