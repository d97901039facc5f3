"""Plane geometry shared by the Rerun sink and the report figures.

Convex hulls of the leaders, danger circles of the obstacles, state-constraint
half-planes clipped to the workspace, workspace bounds of a scenario and the
per-agent colour palette.  Pure numpy; no viewer or plotting imports.
"""

from __future__ import annotations

import numpy as np

from wire.expr import Expr
from wire.scenario import Scenario

__all__ = [
    "PALETTE",
    "follower_color",
    "convex_hull",
    "circle",
    "circles",
    "clip_halfplane_boundary",
    "workspace_bounds",
]

#: matplotlib's tab10 then the light half of tab20, as RGB bytes (no matplotlib import needed)
PALETTE: tuple[tuple[int, int, int], ...] = (
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
    (174, 199, 232), (255, 187, 120), (152, 223, 138), (255, 152, 150), (197, 176, 213),
    (196, 156, 148), (247, 182, 210), (199, 199, 199), (219, 219, 141), (158, 218, 229),
)


def follower_color(fid: int) -> tuple[int, int, int]:
    """The colour of follower ``fid`` (stable across views, figures and runs).

    Parameters
    ----------
    fid : int
        Agent id (1-based in the scenarios).

    Returns
    -------
    tuple of int
        RGB bytes.
    """
    return PALETTE[(int(fid) - 1) % len(PALETTE)]


def convex_hull(points: np.ndarray) -> np.ndarray:
    """Convex hull of 2-D points (Andrew's monotone chain), counter-clockwise.

    Parameters
    ----------
    points : (n, 2) array

    Returns
    -------
    (h, 2) array
        Hull vertices without repeating the first one; degenerate inputs return the unique points.
    """
    pts = np.unique(np.asarray(points, dtype=float).reshape(-1, 2), axis=0)
    if len(pts) <= 2:
        return pts

    def cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    lower: list[np.ndarray] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list[np.ndarray] = []
    for p in pts[::-1]:
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def circle(center: np.ndarray, radius: float, n: int = 48) -> np.ndarray:
    """A closed polyline (n + 1, 2) approximating the circle of ``radius`` about ``center``."""
    a = np.linspace(0.0, 2.0 * np.pi, n + 1)
    return np.column_stack([center[0] + radius * np.cos(a), center[1] + radius * np.sin(a)])


def circles(centers: np.ndarray, radii: np.ndarray, n: int = 48) -> np.ndarray:
    """Closed polylines for several circles at once, shape (k, n + 1, 2)."""
    a = np.linspace(0.0, 2.0 * np.pi, n + 1)
    unit = np.column_stack([np.cos(a), np.sin(a)])
    return np.asarray(centers, float)[:, None, :] + np.asarray(radii, float)[:, None, None] * unit[None]


def clip_halfplane_boundary(a: np.ndarray, b: float, bounds: tuple[float, float, float, float]) -> np.ndarray | None:
    """The segment of the line ``a . q = b`` inside the box ``(xmin, ymin, xmax, ymax)``.

    Parameters
    ----------
    a : (2,) array
        Normal of the constraint ``a . q <= b``.
    b : float
    bounds : tuple of float

    Returns
    -------
    (2, 2) array or None
        End points, or None when the line misses the box (or ``a`` is zero).
    """
    a = np.asarray(a, dtype=float)
    xmin, ymin, xmax, ymax = bounds
    if np.allclose(a, 0.0):
        return None
    pts: list[tuple[float, float]] = []
    if abs(a[1]) > 1e-12:
        for x in (xmin, xmax):
            y = (b - a[0] * x) / a[1]
            if ymin - 1e-9 <= y <= ymax + 1e-9:
                pts.append((x, y))
    if abs(a[0]) > 1e-12:
        for y in (ymin, ymax):
            x = (b - a[1] * y) / a[0]
            if xmin - 1e-9 <= x <= xmax + 1e-9:
                pts.append((x, y))
    uniq = np.unique(np.round(np.array(pts, dtype=float), 9), axis=0) if pts else np.zeros((0, 2))
    if len(uniq) < 2:
        return None
    # the two points farthest apart (a corner hit can produce duplicates)
    d = np.linalg.norm(uniq[:, None] - uniq[None], axis=-1)
    i, j = np.unravel_index(int(np.argmax(d)), d.shape)
    return np.array([uniq[i], uniq[j]])


def _sample_paths(rows: list[list[str]], ts: np.ndarray) -> np.ndarray:
    """Positions (len(ts), n, 2) of bodies whose coordinates are expressions in t."""
    out = np.zeros((len(ts), len(rows), 2))
    for i, row in enumerate(rows):
        for j, text in enumerate(row[:2]):
            out[:, i, j] = Expr(text).jet_array(ts)[0]
    return out


def workspace_bounds(sc: Scenario, margin: float = 0.08, samples: int = 400) -> tuple[float, float, float, float]:
    """A box around the follower starts and the leaders' paths over the whole run.

    Obstacles count only where they pass within the leaders' region (ob2 of the paper
    leaves the workspace), so the box frames the containment task.

    Parameters
    ----------
    sc : Scenario
    margin : float
        Relative padding on each side.
    samples : int
        Time samples of the leader paths.

    Returns
    -------
    tuple of float
        ``(xmin, ymin, xmax, ymax)``.
    """
    ts = np.linspace(0.0, sc.run.duration_s, samples)
    pts = [np.array([f.q0[:2] for f in sc.follower], dtype=float)]
    if sc.leader:
        pts.append(_sample_paths([ld.position for ld in sc.leader], ts).reshape(-1, 2))
    allp = np.vstack(pts)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    if sc.obstacle:
        ob = _sample_paths([o.position for o in sc.obstacle], ts)
        span = np.maximum(hi - lo, 1.0)
        near = np.all((ob >= lo - 0.05 * span) & (ob <= hi + 0.05 * span), axis=-1)
        for k, o in enumerate(sc.obstacle):
            sel = ob[near[:, k], k]
            if len(sel):
                lo = np.minimum(lo, sel.min(axis=0) - o.radius)
                hi = np.maximum(hi, sel.max(axis=0) + o.radius)
    pad = margin * np.maximum(hi - lo, 1.0)
    lo, hi = lo - pad, hi + pad
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])
