"""The paper's figures from run directories (matplotlib, Agg backend).

* :func:`fig_paths`      Fig. 2  paths of the agents, leaders' hull snapshots, obstacles, constraints
* :func:`fig_errors`     Fig. 3  containment error of every follower
* :func:`fig_snapshots`  Fig. 4  CBF vs APF side by side over time windows
* :func:`fig_barriers`   Fig. 5  s_k of every barrier over time (min over followers, zero line)
* :func:`fig_tracking`   Fig. 6  tracking error of each filter variant
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from corral.viz.geometry import circle, clip_halfplane_boundary, convex_hull, follower_color  # noqa: E402

from .load import RunData  # noqa: E402

__all__ = ["fig_paths", "fig_errors", "fig_barriers", "fig_snapshots", "fig_instants", "fig_tracking", "save",
           "PAPER_WINDOWS", "PAPER_INSTANTS", "snapshot_windows", "snapshot_instants"]

log = logging.getLogger("corral.report")

#: the snapshot windows (a)-(c) of Fig. 4
PAPER_WINDOWS: tuple[tuple[float, float], ...] = ((10.0, 106.0), (297.0, 439.0), (551.0, 691.0))
#: the snapshot instants (d)-(o) of Fig. 4
PAPER_INSTANTS: tuple[float, ...] = (170.0, 180.0, 190.0, 215.0, 475.0, 490.0, 510.0, 525.0, 777.0, 790.0, 810.0, 820.0)


def _rgb(fid: int) -> tuple[float, float, float]:
    r, g, b = follower_color(fid)
    return (r / 255, g / 255, b / 255)


def save(fig: Any, path: Path, dpi: int = 130) -> Path:
    """Write ``fig`` to ``path`` (PNG) and close it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    log.info("wrote %s", path)
    return path


def _bounds(run: RunData, sel: slice | np.ndarray = slice(None)) -> tuple[float, float, float, float]:
    s = run.series
    pts = [s["q"][sel].reshape(-1, 2)]
    if "leaders" in s and s["leaders"].size:
        pts.append(s["leaders"][sel].reshape(-1, 2))
    allp = np.vstack(pts)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    pad = 0.08 * np.maximum(hi - lo, 1.0)
    return float(lo[0] - pad[0]), float(lo[1] - pad[1]), float(hi[0] + pad[0]), float(hi[1] + pad[1])


def _draw_world(ax: Any, run: RunData, sel: np.ndarray, hull_at: Sequence[int], obstacle_at: int,
                bounds: tuple[float, float, float, float]) -> None:
    """Paths over ``sel``, hulls at ``hull_at``, obstacles at ``obstacle_at``, constraints."""
    s = run.series
    ids = run.follower_ids
    t = s["t"]
    if "leaders" in s and s["leaders"].size:
        L = s["leaders"]
        for j in range(L.shape[1]):
            ax.plot(L[sel, j, 0], L[sel, j, 1], color="0.55", lw=0.8, ls="--", zorder=1)
        for k in hull_at:
            h = convex_hull(L[k])
            if len(h) >= 3:
                ax.fill(h[:, 0], h[:, 1], facecolor="0.85", edgecolor="0.35", lw=0.8, alpha=0.5, zorder=0)
                ax.annotate(f"{t[k]:.0f}s", h.mean(axis=0), fontsize=6, color="0.3", ha="center")
    q = s["q"]
    for i, fid in enumerate(ids):
        c = _rgb(fid)
        ax.plot(q[sel, i, 0], q[sel, i, 1], color=c, lw=1.1, label=f"F{fid}", zorder=3)
        ax.plot(q[sel, i, 0][-1:], q[sel, i, 1][-1:], "o", color=c, ms=3, zorder=4)
    if "obstacles" in s and s["obstacles"].size:
        ob = s["obstacles"]
        radii = [o.radius for o in run.scenario.obstacle] if run.scenario is not None else [0.0] * ob.shape[1]
        names = run.barriers[: ob.shape[1]]
        for k in range(ob.shape[1]):
            path = ob[sel, k]
            if np.ptp(path, axis=0).max() > 1e-6:
                ax.plot(path[:, 0], path[:, 1], color="tab:red", lw=0.7, ls=":", zorder=2)
            cen = ob[obstacle_at, k]
            if radii[k] > 0:
                cc = circle(cen, radii[k])
                ax.fill(cc[:, 0], cc[:, 1], facecolor=(0.9, 0.2, 0.2, 0.18), edgecolor="tab:red", lw=1.0, zorder=2)
            ax.plot(*cen, "x", color="tab:red", ms=4, zorder=2)
            xmin, ymin, xmax, ymax = bounds
            if xmin <= cen[0] <= xmax and ymin <= cen[1] <= ymax:
                ax.annotate(names[k], cen, fontsize=7, color="tab:red", xytext=(3, 3), textcoords="offset points")
    if run.scenario is not None:
        for i, con in enumerate(run.scenario.constraint):
            seg = clip_halfplane_boundary(np.asarray(con.a[:2]), con.b, bounds)
            if seg is not None:
                ax.plot(seg[:, 0], seg[:, 1], color="tab:orange", lw=1.5, zorder=2)
                n = np.asarray(con.unit()[0][:2], float)
                mid = seg.mean(axis=0)
                ax.annotate(con.name or f"c{i + 1}", mid, fontsize=7, color="tab:orange",
                            xytext=tuple(8 * n), textcoords="offset points")
                # hatch a thin band on the forbidden side
                band = np.vstack([seg, seg[::-1] + 0.02 * (bounds[2] - bounds[0]) * n])
                ax.fill(band[:, 0], band[:, 1], facecolor="none", edgecolor="tab:orange", hatch="///", lw=0, zorder=1)
    ax.set_xlim(bounds[0], bounds[2])
    ax.set_ylim(bounds[1], bounds[3])
    ax.set_aspect("equal")
    ax.set_xlabel("q(1)")
    ax.set_ylabel("q(2)")


def fig_paths(run: RunData, n_hulls: int = 6) -> Any:
    """Fig. 2: the moving paths of the agents.

    Parameters
    ----------
    run : RunData
    n_hulls : int
        Snapshots of the leaders' convex hull, evenly spaced in time.
    """
    T = len(run.series["t"])
    fig, ax = plt.subplots(figsize=(7.5, 7))
    hull_at = np.unique(np.linspace(0, T - 1, n_hulls).round().astype(int))
    _draw_world(ax, run, np.arange(T), hull_at, T - 1, _bounds(run))
    ax.set_title(f"Paths of agents - {run.label}, t = 0..{run.series['t'][-1]:.0f} s")
    ax.legend(fontsize=7, ncol=2, loc="best")
    return fig


def _shade_active(ax: Any, t: np.ndarray, active: np.ndarray) -> None:
    """Grey bands where any follower's safety filter acted."""
    if active.size == 0 or not active.any():
        return
    edges = np.diff(np.concatenate([[0], active.astype(int), [0]]))
    for a, b in zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]):
        ax.axvspan(t[a], t[min(b, len(t) - 1)], color="0.9", zorder=0, lw=0)


def fig_errors(run: RunData) -> Any:
    """Fig. 3: containment tracking error |q_i - target_i| of every follower (grey: a filter acted)."""
    s = run.series
    t, err = s["t"], s["err"]
    fig, ax = plt.subplots(figsize=(8, 4))
    _shade_active(ax, t, s["mode"].any(axis=1) if "mode" in s else np.zeros(0, bool))
    for i, fid in enumerate(run.follower_ids):
        ax.plot(t, err[:, i], color=_rgb(fid), lw=1.0, label=f"F{fid}")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("containment error")
    ax.set_title(f"Containment tracking error - {run.label}")
    ax.legend(fontsize=7, ncol=5)
    ax.grid(alpha=0.3)
    return fig


def fig_barriers(run: RunData) -> Any:
    """Fig. 5: s_k over time, one panel per barrier (followers thin, min over followers bold, zero line)."""
    s = run.series
    t, S = s["t"], s["s"]
    names = run.barriers
    nb = S.shape[-1]
    ncol = min(4, max(nb, 1))
    nrow = int(np.ceil(nb / ncol)) if nb else 1
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.6 * ncol, 2.8 * nrow), squeeze=False)
    for k in range(nrow * ncol):
        ax = axes[k // ncol][k % ncol]
        if k >= nb:
            ax.axis("off")
            continue
        for i, fid in enumerate(run.follower_ids):
            ax.plot(t, S[:, i, k], color=_rgb(fid), lw=0.6, alpha=0.6)
        smin = S[:, :, k].min(axis=1)
        ax.plot(t, smin, color="k", lw=1.3, label="min over followers")
        ax.axhline(0.0, color="tab:red", lw=1.0, ls="--")
        # squared distances span decades: symlog keeps the approach to 0 visible
        if np.nanmax(np.abs(S[:, :, k])) > 50 * max(np.nanmin(np.abs(smin)), 1.0):
            ax.set_yscale("symlog", linthresh=1.0)
        bad = smin <= 0
        if bad.any():
            ax.plot(t[bad], smin[bad], "r.", ms=3)
        ax.set_title(f"s{k + 1}: {names[k] if k < len(names) else ''}  (min {np.nanmin(smin):.3g})", fontsize=9)
        ax.set_xlabel("t (s)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    fig.suptitle(f"Values of s_k - {run.label}")
    fig.tight_layout()
    return fig


def snapshot_windows(duration: float, windows: Sequence[tuple[float, float]] = PAPER_WINDOWS) -> list[tuple[float, float]]:
    """The paper's windows that fit in ``duration``; else three equal parts of the run."""
    fit = [(a, b) for a, b in windows if b <= duration + 1e-9]
    if fit:
        return fit
    edges = np.linspace(0.0, duration, 4)
    return [(float(a), float(b)) for a, b in zip(edges[:-1], edges[1:])]


def fig_snapshots(cbf: RunData, apf: RunData, windows: Sequence[tuple[float, float]] | None = None) -> Any:
    """Fig. 4-like: the same windows of a CBF run (left) and an APF run (right).

    Parameters
    ----------
    cbf, apf : RunData
    windows : list of (t0, t1) or None
        Default: :func:`snapshot_windows` of the shorter run.
    """
    dur = min(float(cbf.series["t"][-1]), float(apf.series["t"][-1]))
    wins = list(windows) if windows else snapshot_windows(dur)
    fig, axes = plt.subplots(len(wins), 2, figsize=(10, 4.6 * len(wins)), squeeze=False)
    for r, (a, b) in enumerate(wins):
        sels = []
        for run in (cbf, apf):
            t = run.series["t"]
            sels.append(np.nonzero((t >= a - 1e-9) & (t <= b + 1e-9))[0])
        # one box for both columns so the panels compare directly
        boxes = [_bounds(run, sel) for run, sel in zip((cbf, apf), sels) if len(sel)]
        if not boxes:
            continue
        box = (min(x[0] for x in boxes), min(x[1] for x in boxes), max(x[2] for x in boxes), max(x[3] for x in boxes))
        for c, (run, sel) in enumerate(zip((cbf, apf), sels)):
            ax = axes[r][c]
            if len(sel) == 0:
                ax.axis("off")
                continue
            _draw_world(ax, run, sel, [int(sel[-1])], int(sel[-1]), box)
            viol = run.series["s"][sel].min(axis=(0, 1)) if "s" in run.series else np.zeros(0)
            worst = f", min s = {viol.min():.3g}" if viol.size else ""
            ax.set_title(f"({chr(97 + r)}) {run.label}: t = {a:.0f}-{b:.0f} s{worst}", fontsize=9)
    axes[0][0].legend(fontsize=6, ncol=2, loc="best")
    fig.suptitle("Snapshots during obstacle avoidance: CBF (left) vs APF (right)")
    fig.tight_layout()
    return fig


def snapshot_instants(duration: float, instants: Sequence[float] = PAPER_INSTANTS, n: int = 4) -> list[float]:
    """The paper's instants (d)-(o) within ``duration``; else ``n`` evenly spaced instants of the run."""
    fit = [t for t in instants if t <= duration + 1e-9]
    if fit:
        return fit
    return [float(t) for t in np.linspace(duration / n, duration, n)]


def fig_instants(cbf: RunData, apf: RunData, instants: Sequence[float] | None = None, tail_s: float = 20.0) -> Any:
    """Fig. 4 (d)-(o)-like: CBF and APF followers at single instants, with the last ``tail_s`` of their paths.

    Parameters
    ----------
    cbf, apf : RunData
    instants : list of float or None
        Default: :func:`snapshot_instants` of the shorter run.
    tail_s : float
        Length of the path drawn behind every follower.
    """
    dur = min(float(cbf.series["t"][-1]), float(apf.series["t"][-1]))
    ts = list(instants) if instants else snapshot_instants(dur)
    ncol = min(4, len(ts))
    nrow = int(np.ceil(len(ts) / ncol))
    fig, axes = plt.subplots(2 * nrow, ncol, figsize=(3.4 * ncol, 3.3 * 2 * nrow), squeeze=False)
    for n, t0 in enumerate(ts):
        r, c = divmod(n, ncol)
        for row, run in ((2 * r, cbf), (2 * r + 1, apf)):
            ax = axes[row][c]
            t = run.series["t"]
            k = int(np.argmin(np.abs(t - t0)))
            sel = np.nonzero((t >= t[k] - tail_s) & (t <= t[k]))[0]
            _draw_world(ax, run, sel, [k], k, _bounds(run, sel))
            ax.set_title(f"({chr(100 + n)}) {_short_label(run)} t = {t[k]:.0f} s", fontsize=8)
            ax.tick_params(labelsize=6)
            ax.set_xlabel("")
            ax.set_ylabel("")
    for k in range(len(ts), nrow * ncol):
        r, c = divmod(k, ncol)
        axes[2 * r][c].axis("off")
        axes[2 * r + 1][c].axis("off")
    fig.suptitle("Snapshots at single instants: CBF (upper row of each pair) vs APF (lower)")
    fig.tight_layout()
    return fig


def _short_label(run: RunData) -> str:
    """``OB-CBF`` of ``OB-CBF (ecbf)``: small panels have no room for the barrier."""
    return run.label.split(" ")[0]


def fig_tracking(runs: Sequence[RunData], reduce: str = "mean") -> Any:
    """Fig. 6: tracking (containment) error of each run/filter variant over time.

    Parameters
    ----------
    runs : list of RunData
    reduce : {"mean", "max"}
        Over the followers.
    """
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for n, run in enumerate(runs):
        t, err = run.series["t"], run.series["err"]
        y = err.mean(axis=1) if reduce == "mean" else err.max(axis=1)
        color = plt.cm.tab10(n % 10)
        axes[0].plot(t, y, color=color, lw=1.2, label=run.label)
        axes[1].semilogy(t, np.maximum(y, 1e-6), color=color, lw=1.0)
    axes[0].set_ylabel(f"{reduce} containment error")
    axes[1].set_ylabel("log scale")
    axes[1].set_xlabel("t (s)")
    axes[0].legend(fontsize=8)
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].set_title("Tracking errors of the filter variants")
    fig.tight_layout()
    return fig
