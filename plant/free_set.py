"""Distance from points to the free set F(t) = {a_j . q <= b_j} minus the open discs |q - p_k| < R_k.

A follower that stays safe stays in F(t), so its containment error |q_i - target_i| is at least
dist(target_i, F(t)): the largest of these over the followers is a lower bound of the run's
containment error (17) at that sample for ANY safe controller (``summary.json``'s
``containment_error.bound_mean``; the excess over it is the controller's).

Exact in the plane (d = 2): the nearest point of a closed set bounded by lines and circles is
either the point itself (inside F), a point where one boundary is active -- the radial projection
onto a circle or the orthogonal projection onto a line (a local minimum of the distance along that
boundary) -- or a vertex where two boundaries meet (circle-circle, circle-line, line-line
intersections).  Every candidate is tested for membership of F and the nearest member kept.
Pure numpy, vectorised over the points.
"""

from __future__ import annotations

import numpy as np

__all__ = ["free_set_distance", "free_set_vertices", "in_free_set"]

#: membership tolerance, relative to the geometry's scale (a vertex lies exactly on two boundaries)
_TOL = 1e-9


def in_free_set(x: np.ndarray, centres: np.ndarray, radii: np.ndarray, con_a: np.ndarray, con_b: np.ndarray,
                tol: float = 0.0) -> np.ndarray:
    """(n,) whether each point of x (n, 2) lies in F (closed: on a circle or a line counts as in)."""
    ok = np.ones(x.shape[0], dtype=bool)
    if radii.size:
        diff = x[:, None, :] - centres[None, :, :]
        dist = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
        ok &= np.all(dist >= radii[None, :] - tol * (1.0 + radii[None, :]), axis=1)
    if con_b.size:
        ok &= np.all(x @ con_a.T <= con_b[None, :] + tol * (1.0 + np.abs(con_b[None, :])), axis=1)
    return ok


def _perp(v: np.ndarray) -> np.ndarray:
    return np.stack([-v[..., 1], v[..., 0]], axis=-1)


def free_set_vertices(centres: np.ndarray, radii: np.ndarray, con_a: np.ndarray, con_b: np.ndarray) -> np.ndarray:
    """(nv, 2) every intersection of two boundaries (circle-circle, circle-line, line-line), members of F or not."""
    out = [np.zeros((0, 2))]
    no, nc = radii.size, con_b.size
    if no >= 2:
        i, j = np.triu_indices(no, k=1)
        dvec = centres[j] - centres[i]
        d = np.sqrt(np.einsum("ij,ij->i", dvec, dvec))
        ri, rj = radii[i], radii[j]
        ok = (d > 0) & (d <= ri + rj) & (d >= np.abs(ri - rj))
        if ok.any():
            dvec, d, ri, rj, ci = dvec[ok], d[ok], ri[ok], rj[ok], centres[i][ok]
            a = (ri * ri - rj * rj + d * d) / (2.0 * d)
            h = np.sqrt(np.maximum(ri * ri - a * a, 0.0))
            u = dvec / d[:, None]
            foot = ci + a[:, None] * u
            out += [foot + h[:, None] * _perp(u), foot - h[:, None] * _perp(u)]
    if nc:
        na = np.linalg.norm(con_a, axis=1)
        n = con_a / na[:, None]
        c = con_b / na
        if no:
            delta = c[None, :] - centres @ n.T  # (no, nc): signed distance of each centre to each line
            ok = np.abs(delta) <= radii[:, None]
            if ok.any():
                k, j = np.nonzero(ok)
                foot = centres[k] + delta[k, j][:, None] * n[j]
                half = np.sqrt(np.maximum(radii[k] ** 2 - delta[k, j] ** 2, 0.0))
                out += [foot + half[:, None] * _perp(n[j]), foot - half[:, None] * _perp(n[j])]
        if nc >= 2:
            i, j = np.triu_indices(nc, k=1)
            det = n[i, 0] * n[j, 1] - n[i, 1] * n[j, 0]
            ok = np.abs(det) > 1e-12
            if ok.any():
                i, j, det = i[ok], j[ok], det[ok]
                x = (c[i] * n[j, 1] - c[j] * n[i, 1]) / det
                y = (n[i, 0] * c[j] - n[j, 0] * c[i]) / det
                out.append(np.stack([x, y], axis=1))
    return np.concatenate(out, axis=0)


def free_set_distance(y: np.ndarray, centres: np.ndarray, radii: np.ndarray, con_a: np.ndarray,
                      con_b: np.ndarray) -> np.ndarray:
    """(m,) distance of each point y (m, 2) to F (0 inside F; inf if F has no candidate point, i.e. is empty).

    Parameters
    ----------
    y : (m, 2) points (the followers' containment targets).
    centres : (no, 2) disc centres at the sample's time; radii : (no,) their radii.
    con_a : (nc, 2), con_b : (nc,) the half-planes a . q <= b.
    """
    y = np.asarray(y, dtype=float)
    m = y.shape[0]
    scale = 1.0 + float(np.abs(centres).max(initial=0.0)) + float(np.abs(y).max(initial=0.0))
    tol = _TOL * scale
    out = np.where(in_free_set(y, centres, radii, con_a, con_b), 0.0, np.inf)
    need = out > 0
    if not need.any():
        return out
    ys = y[need]
    cands = []
    if radii.size:  # radial projections onto every circle
        diff = ys[:, None, :] - centres[None, :, :]
        dist = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
        u = np.where(dist[..., None] > 0, diff / np.maximum(dist, 1e-300)[..., None], np.array([1.0, 0.0]))
        cands.append(centres[None, :, :] + radii[None, :, None] * u)
    if con_b.size:  # orthogonal projections onto every line
        viol = ys @ con_a.T - con_b[None, :]
        cands.append(ys[:, None, :] - (viol / np.einsum("ij,ij->i", con_a, con_a)[None, :])[..., None] * con_a[None])
    verts = free_set_vertices(centres, radii, con_a, con_b)
    verts = verts[in_free_set(verts, centres, radii, con_a, con_b, tol)]
    best = np.full(ys.shape[0], np.inf)
    if cands:
        pts = np.concatenate(cands, axis=1)  # (k, c, 2)
        k, c = pts.shape[:2]
        flat = pts.reshape(k * c, 2)
        ok = in_free_set(flat, centres, radii, con_a, con_b, tol).reshape(k, c)
        d = np.linalg.norm(pts - ys[:, None, :], axis=2)
        best = np.min(np.where(ok, d, np.inf), axis=1)
    if verts.shape[0]:
        dv = np.linalg.norm(verts[None, :, :] - ys[:, None, :], axis=2).min(axis=1)
        best = np.minimum(best, dv)
    out[need] = best
    assert out.shape == (m,)
    return out
