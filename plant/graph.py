"""Communication graph: L_A, L1, L2, per-class L_{1,a}, L_{2,a}; containment targets.

Conventions (Section II-B): ``a_ik = 1`` when agent ``i`` receives agent ``k``'s
information, i.e. the scenario edge ``[k, i]`` (from -> to).  Followers are
indexed in the order of the scenario's ``[[follower]]`` tables, leaders in the
order of ``[[leader]]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wire.scenario import Scenario

__all__ = ["Graph", "build_graph", "containment_targets", "in_convex_hull", "hull_weights"]


@dataclass(frozen=True)
class Graph:
    """Laplacian blocks of the swarm graph.

    Attributes
    ----------
    follower_ids, leader_ids : tuple of int
        Agent ids in index order.
    L1 : (m, m) ndarray
        Follower-follower block of L_A (eq. 3).
    L2 : (m, n) ndarray
        Follower-leader block of L_A.
    L1_classes, L2_classes : tuple of ndarray
        One pair per delay class a, with sum_a L1_a = L1 and sum_a L2_a = L2 (eq. 4).
    """

    follower_ids: tuple[int, ...]
    leader_ids: tuple[int, ...]
    L1: np.ndarray
    L2: np.ndarray
    L1_classes: tuple[np.ndarray, ...]
    L2_classes: tuple[np.ndarray, ...]

    @property
    def m(self) -> int:
        return len(self.follower_ids)

    @property
    def n(self) -> int:
        return len(self.leader_ids)

    @property
    def LA(self) -> np.ndarray:
        """Full Laplacian L_A of eq. (3), followers first."""
        m, n = self.m, self.n
        out = np.zeros((m + n, m + n))
        out[:m, :m] = self.L1
        out[:m, m:] = self.L2
        return out

    def containment_matrix(self) -> np.ndarray:
        """W = -L1^{-1} L2 (m x n): row i gives follower i's convex weights over leaders."""
        return -np.linalg.solve(self.L1, self.L2)


def _class_laplacians(edges: list[tuple[int, int]], f_index: dict[int, int], l_index: dict[int, int]) -> tuple[np.ndarray, np.ndarray]:
    m, n = len(f_index), len(l_index)
    L1 = np.zeros((m, m))
    L2 = np.zeros((m, n))
    for src, dst in edges:
        i = f_index[dst]
        L1[i, i] += 1.0
        if src in f_index:
            L1[i, f_index[src]] -= 1.0
        else:
            L2[i, l_index[src]] -= 1.0
    return L1, L2


def build_graph(sc: Scenario) -> Graph:
    """Laplacians of a validated scenario."""
    f_index = {fid: i for i, fid in enumerate(sc.follower_ids)}
    l_index = {lid: i for i, lid in enumerate(sc.leader_ids)}
    L1s, L2s = [], []
    for dc in sc.delay_class:
        a, b = _class_laplacians([(int(e[0]), int(e[1])) for e in dc.edges], f_index, l_index)
        L1s.append(a)
        L2s.append(b)
    return Graph(
        follower_ids=tuple(sc.follower_ids),
        leader_ids=tuple(sc.leader_ids),
        L1=sum(L1s, np.zeros((len(f_index), len(f_index)))),
        L2=sum(L2s, np.zeros((len(f_index), len(l_index)))),
        L1_classes=tuple(L1s),
        L2_classes=tuple(L2s),
    )


def containment_targets(graph: Graph, q_leaders: np.ndarray) -> np.ndarray:
    """Targets -(L1^{-1} L2 (x) I_d) q_L of eq. (5), shape (m, d) from leaders (n, d)."""
    return graph.containment_matrix() @ np.asarray(q_leaders, dtype=float)


def hull_weights(point: np.ndarray, vertices: np.ndarray) -> np.ndarray | None:
    """Convex weights w >= 0, sum w = 1, with w @ vertices == point, or None.

    Solved as a small linear feasibility problem (scipy's HiGHS).
    """
    from scipy.optimize import linprog

    v = np.asarray(vertices, dtype=float)
    p = np.asarray(point, dtype=float)
    n = v.shape[0]
    A_eq = np.vstack([v.T, np.ones((1, n))])
    b_eq = np.concatenate([p, [1.0]])
    res = linprog(np.zeros(n), A_eq=A_eq, b_eq=b_eq, bounds=[(0, None)] * n, method="highs")
    return res.x if res.status == 0 else None


def in_convex_hull(point: np.ndarray, vertices: np.ndarray, tol: float = 1e-9) -> bool:
    """Whether ``point`` lies in the convex hull of the rows of ``vertices``."""
    w = hull_weights(point, vertices)
    return w is not None and bool(np.allclose(w @ np.asarray(vertices, float), point, atol=max(tol, 1e-7)))
