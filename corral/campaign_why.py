"""What happened at each violation of a run: a pure reading of its recorded series.

For every follower-barrier pair that ever had ``s <= 0`` :func:`violation_details`
gives the first recorded time, the deepest penetration (in length units: the
clearance ``h = |q - q_ob| - r`` or ``(b - a.q)/|a|``), the follower's speed,
the obstacle's speed, whether the filter was active, the largest torque just
before, and the other barriers within :data:`NEAR` of the follower (a gap or a
squeeze when there are any).  :func:`mechanism` turns that into a short label.
"""

from __future__ import annotations

import numpy as np

from wire.scenario import Scenario

__all__ = ["clearances", "violation_details", "mechanism", "NEAR"]

#: another barrier closer than this (length units) at the violation makes it a gap or squeeze
NEAR = 1.0


def clearances(sc: Scenario, q: np.ndarray, obstacles: np.ndarray) -> np.ndarray:
    """h per (frame, follower, barrier): obstacles first, then half-planes (the order of barrier_names)."""
    cols = []
    if sc.obstacle:
        radii = np.array([ob.radius for ob in sc.obstacle])
        cols.append(np.linalg.norm(q[:, :, None, :] - obstacles[:, None, :, :], axis=-1) - radii)
    if sc.constraint:
        units = [c.unit() for c in sc.constraint]
        a = np.array([u for u, _ in units], dtype=float)
        b = np.array([bu for _, bu in units], dtype=float)
        cols.append(b - q @ a.T)
    return np.concatenate(cols, axis=2) if cols else np.zeros(q.shape[:2] + (0,))


def violation_details(sc: Scenario, series: dict[str, np.ndarray], names: list[str], tau_max: float,
                      limit: int = 8) -> list[dict]:
    """One entry per violating pair (at most ``limit``, earliest first)."""
    t, q, dq = series["t"], series["q"], series["dq"]
    if t.size == 0:
        return []
    h = clearances(sc, q, series["obstacles"])
    ob_speed = np.zeros((t.size, len(sc.obstacle)))
    if t.size > 1 and sc.obstacle:
        ob_speed[1:] = np.linalg.norm(np.diff(series["obstacles"], axis=0), axis=-1) / np.diff(t)[:, None]
        ob_speed[0] = ob_speed[1]
    out = []
    fids = sc.follower_ids
    for i, j in zip(*np.nonzero((h <= 0).any(axis=0))):
        k0 = int(np.argmax(h[:, i, j] <= 0))
        kmin = int(np.argmin(h[:, i, j]))
        before = slice(max(k0 - 20, 0), k0 + 1)
        near = [names[jj] for jj in range(h.shape[2]) if jj != j and h[k0, i, jj] < NEAR]
        d = {
            "pair": f"{fids[i]}:{names[j]}",
            "t_s": float(t[k0]),
            "depth": float(-h[kmin, i, j]),
            "t_deepest_s": float(t[kmin]),
            "speed": float(np.linalg.norm(dq[k0, i])),
            "obstacle_speed": float(ob_speed[k0, j]) if j < len(sc.obstacle) else 0.0,
            "filter_active_before": bool(np.any(series["mode"][before, i])),
            "tau_max_before": float(np.abs(series["tau"][before, i]).max()),
            "near": near,
        }
        d["mechanism"] = mechanism(d, tau_max, is_obstacle=j < len(sc.obstacle))
        out.append(d)
    out.sort(key=lambda d: d["t_s"])
    return out[:limit]


def mechanism(d: dict, tau_max: float, is_obstacle: bool) -> str:
    """A short label for one violation (the rules are in the order they are tested)."""
    if not d["filter_active_before"]:
        return "filter never bound before the crossing (rows inactive up to s <= 0)"
    if d["tau_max_before"] >= 0.98 * tau_max:
        return "torque saturated at tau_max just before"
    if d["near"]:
        return f"squeezed between {'an obstacle' if is_obstacle else 'a half-plane'} and {', '.join(d['near'])}"
    if d["speed"] < 0.5 and d["obstacle_speed"] < 0.05:
        return "slow drift into a static barrier with the filter active (model-error margin too small)"
    if d["obstacle_speed"] >= 0.05:
        return "moving obstacle overran a filtered follower"
    return "fast approach with the filter active (sampling / model-error margin)"
