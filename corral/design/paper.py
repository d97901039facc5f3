"""The paper's conditions (Theorem 1, (29)-(33), Appendix A) as printed, and why they fail.

Every condition is built as a cvxpy problem with strict inequalities written
as ``>= eps I`` (all are homogeneous, so eps = 1 loses nothing) and solved;
each result carries a one-line reason that names the block responsible.  The
analytic arguments are in ``docs/design.md``; the tests check them
numerically.  Block conventions: n = 2 m (d = 1, the kron I_d factor drops
out), A = [[0, I], [0, 0]], B_a = diag(-sigma L_{1,a}, -lambda L_{1,a}).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import cvxpy as cp
import numpy as np

__all__ = [
    "PaperCheck",
    "block_A",
    "block_B",
    "gamma_bar",
    "theta_bar",
    "pi_bar",
    "w_structure_residual",
    "w_structure",
    "reduced_class",
]

EPS = 1.0


@dataclass(frozen=True)
class PaperCheck:
    """Outcome of one printed condition: ``feasible`` and a one-line ``reason``."""

    feasible: bool
    reason: str
    status: str = ""
    size: int = 0


def block_A(m: int) -> np.ndarray:
    """A of (22) for d = 1: [[0, I_m], [0, 0]]."""
    A = np.zeros((2 * m, 2 * m))
    A[:m, m:] = np.eye(m)
    return A


def block_B(L: np.ndarray, sigma: float, lam: float) -> np.ndarray:
    """B_a of (22) for d = 1: diag(-sigma L_{1,a}, -lambda L_{1,a})."""
    m = L.shape[0]
    B = np.zeros((2 * m, 2 * m))
    B[:m, :m] = -sigma * L
    B[m:, m:] = -lam * L
    return B


def _solve(cons: list[cp.Constraint]) -> str:
    prob = cp.Problem(cp.Minimize(0), cons)
    try:
        prob.solve(solver="CLARABEL")
    except cp.SolverError as exc:  # pragma: no cover
        return f"solver error: {exc}"
    return str(prob.status)


def _sym(n: int, name: str) -> cp.Variable:
    return cp.Variable((n, n), symmetric=True, name=name)


def gamma_bar(X: int, gamma: float, phi: float, m: int = 1) -> PaperCheck:
    """Appendix A's Gamma-bar < 0 (Q1 = P1, Q2 = P2, W free) for one class block.

    Gamma-bar does not contain the graph (W is free), and with the hat
    matrices I_X kron (.) it splits into identical class blocks, so one
    block of order 5 n, n = 2 m, decides it; m = 1 is the default.
    """
    n = 2 * m
    A = block_A(m)
    Z1, Z2, Z3 = _sym(n, "Z1"), _sym(n, "Z2"), _sym(n, "Z3")
    W = cp.Variable((n, n), name="W")
    O = np.zeros((n, n))
    G = cp.bmat(
        [
            [Z1 @ A.T + A @ Z1 + 2 * Z1, X * W + Z1 - Z2, Z1 @ A.T, Z3, Z1],
            [(X * W + Z1 - Z2).T, (gamma - 3.0) * Z2, X * W.T, Z3, O],
            [(Z1 @ A.T).T, X * W, -Z3 / phi, O, O],
            [Z3, Z3, O, -Z3 / phi, O],
            [Z1, O, O, O, -Z2],
        ]
    )
    G = (G + G.T) / 2
    cons = [-G >> EPS * np.eye(5 * n)] + [Z >> EPS * np.eye(n) for Z in (Z1, Z2, Z3)]
    status = _solve(cons)
    feasible = status == "optimal"
    reason = (
        "(1,1) block Z1 A' + A Z1 + 2 Z1: for w = [0; v], w'A = 0, so w'(.)w = 2 w'Z1 w > 0 "
        f"for every Z1 > 0 (cvxpy/Clarabel: {status})"
    )
    return PaperCheck(feasible, reason if not feasible else f"feasible ({status})", status, 5 * n)


def theta_bar_schur(L: np.ndarray, sigma: float, lam: float, X: int, gamma: float, phi: float,
                    P1, P2, P3, Q1, Q2, literal: bool = False, bmat=np.block):  # noqa: ANN001
    """The Schur form [[Theta_a + phi G' P3 G, [Q1'; Q2']], [., -P3 / phi]] of Theta-bar's class block.

    Works on numbers (``bmat=np.block``: evaluate it for given matrices) and on cvxpy variables
    (``bmat=cp.bmat``: the LMI of :func:`theta_bar`), so the LMI the solver sees and the matrix a
    test evaluates are the same construction.
    """
    A = block_A(L.shape[0])
    B = block_B(L, sigma, lam)
    q11 = Q1.T + Q2 if literal else Q1.T + Q1
    T11 = A.T @ P1 + P1 @ A + P2 + q11
    T12 = X * (P1 @ B) - Q1.T + Q2
    T22 = (gamma - 1.0) * P2 - Q2.T - Q2
    G = np.hstack([A, X * B])
    Th = bmat([[T11, T12], [T12.T, T22]])
    Th = (Th + Th.T) / 2 + phi * (G.T @ P3 @ G)
    M = bmat([[Th, bmat([[Q1.T], [Q2.T]])], [bmat([[Q1, Q2]]), -P3 / phi]])
    return (M + M.T) / 2


def theta_bar(
    L: np.ndarray, sigma: float, lam: float, X: int, gamma: float, phi: float, literal: bool = False
) -> PaperCheck:
    """Theta-bar < 0 ((30)-(31)) with Q1, Q2 free, for the class block of L = L_{1,a}.

    The hat matrices make Theta-bar block diagonal over the classes, so the
    block of one class is necessary.  Theta-bar < 0 is written by Schur as
    [[Theta_a + phi G' P3 G, [Q1'; Q2']], [., -P3 / phi]] < 0 with
    G = [A, X B_a], an LMI in (P1, P2, P3, Q1, Q2).

    Parameters
    ----------
    literal : bool
        False: Theta_(1,1) contains Q1' + Q1 (the free-weighting lemma (27));
        True: the printed Q1' + Q2 (symmetrised).
    """
    m = L.shape[0]
    n = 2 * m
    P1, P2, P3 = _sym(n, "P1"), _sym(n, "P2"), _sym(n, "P3")
    Q1, Q2 = cp.Variable((n, n), name="Q1"), cp.Variable((n, n), name="Q2")
    M = theta_bar_schur(L, sigma, lam, X, gamma, phi, P1, P2, P3, Q1, Q2, literal, bmat=cp.bmat)
    cons = [-M >> EPS * np.eye(3 * n)] + [P >> EPS * np.eye(n) for P in (P1, P2, P3)]
    status = _solve(cons)
    feasible = status == "optimal"
    rank = int(np.linalg.matrix_rank(L))
    if feasible:
        return PaperCheck(True, f"feasible ({status}); L_1a rank {rank}/{m}", status, 3 * n)
    reason = (
        f"L_1a singular (rank {rank}/{m}): x = [u; 0], L_1a u = 0 gives A x = B_a x = 0 and "
        f"[x; x]'(Theta_a + phi G'P3 G + phi Q'P3^-1 Q)[x; x] = gamma x'P2 x + phi |P3^-1/2 (Q1 + Q2) x|^2 >= 0 "
        f"(cvxpy/Clarabel: {status})"
        if rank < m
        else f"infeasible with L_1a nonsingular (cvxpy/Clarabel: {status})"
    )
    return PaperCheck(False, reason, status, 3 * n)


def pi_bar(X: int, gamma: float, phi: float, sigma: float, lam: float) -> PaperCheck:
    """Pi-bar < 0 ((29), (32)-(33)) on a reduced instance (one follower, d = 1, n = 2).

    The obstruction is the (1,1) block phi^2 P6 + phi^4 / 4 P7 (and the zero
    diagonal blocks Pi(6,6), Pi(7,7)), which does not depend on the dimension.
    """
    n = 2
    I = np.eye(n)
    A = block_A(1)
    B = block_B(np.eye(1), sigma, lam)
    Bbar = np.hstack([B] * X)
    one = np.ones((X, 1))
    R1 = R2 = R4 = R5 = R6 = I
    R3 = R7 = np.kron(one, I)
    P = {i: _sym(n, f"P{i}") for i in range(1, 8)}
    P3h = cp.kron(np.eye(X), P[3])
    dims = [n, n, n * X, n, n, n, n * X]
    blocks: dict[tuple[int, int], object] = {
        (1, 1): phi**2 * P[6] + phi**4 / 4 * P[7],
        (1, 2): phi * R1,
        (1, 4): -phi * R1,
        (2, 2): phi * X * P[3] + P[4] + X * P[3] - phi**2 * P[7] + 2 * phi * R2,
        (2, 3): phi * R3.T,
        (2, 5): phi * P[7] + phi * R5.T,
        (2, 6): X * P[1] + phi * X * (P[3] @ A) + phi * R6.T,
        (2, 7): phi * X * (P[3] @ Bbar) + phi * R7.T,
        (3, 3): (gamma - 1.0) * P3h,
        (3, 4): -phi * R3,
        (4, 4): -P[4] - 2 * phi * R4,
        (4, 5): -phi * R5.T,
        (4, 6): -phi * R6.T,
        (4, 7): -phi * R7.T,
        (5, 5): -P[7],
    }
    rows = []
    for i in range(1, 8):
        row = []
        for j in range(1, 8):
            if (i, j) in blocks:
                row.append(blocks[(i, j)])
            elif (j, i) in blocks:
                b = blocks[(j, i)]
                row.append(b.T)  # type: ignore[union-attr]
            else:
                row.append(np.zeros((dims[i - 1], dims[j - 1])))
        rows.append(row)
    Pi = cp.bmat(rows)
    Rstack = np.vstack([R1, R2, R3, R4, R5, R6, R7])
    Pib = cp.bmat([[Pi, phi * Rstack], [phi * Rstack.T, -P[6]]])
    Pib = (Pib + Pib.T) / 2
    N = Pib.shape[0]
    cons = [-Pib >> EPS * np.eye(N)] + [P[i] >> EPS * I for i in P]
    status = _solve(cons)
    feasible = status == "optimal"
    reason = (
        "(1,1) block phi^2 P6 + phi^4/4 P7 is positive definite for P6, P7 > 0 "
        f"(and Pi(6,6) = Pi(7,7) = 0) (cvxpy/Clarabel: {status})"
    )
    return PaperCheck(feasible, reason if not feasible else f"feasible ({status})", status, N)


def w_structure_residual(W: np.ndarray, Z2: np.ndarray, L: np.ndarray) -> tuple[float, float, float]:
    """Distance of B = W Z2^-1 from {diag(-s L, -l L)}: (relative residual, s, l) by least squares."""
    m = L.shape[0]
    B = W @ np.linalg.inv(Z2)
    Mb = np.zeros((4 * m * m, 2))
    Mb[: m * m, 0] = -L.ravel()
    Mb[3 * m * m :, 1] = -L.ravel()
    rhs = np.concatenate([B[:m, :m].ravel(), B[:m, m:].ravel(), B[m:, :m].ravel(), B[m:, m:].ravel()])
    (s, lam), *_ = np.linalg.lstsq(Mb, rhs, rcond=None)
    res = float(np.linalg.norm(Mb @ np.array([s, lam]) - rhs) / max(np.linalg.norm(rhs), 1e-300))
    return res, float(s), float(lam)


def w_structure(L_classes: Sequence[np.ndarray], seed: int = 0) -> PaperCheck:
    """The substitution W = B_a Z2 with W free cannot return (sigma, lambda)."""
    L = next((np.asarray(x, float) for x in L_classes if np.linalg.matrix_rank(x) < x.shape[0]), np.asarray(L_classes[0]))
    m = L.shape[0]
    rng = np.random.default_rng(seed)
    G = rng.standard_normal((2 * m, 2 * m))
    Z2 = G @ G.T + 2 * m * np.eye(2 * m)
    W = rng.standard_normal((2 * m, 2 * m))
    res, _, _ = w_structure_residual(W, Z2, L)
    reason = (
        f"B_a = W Z2^-1 is a generic {2 * m}x{2 * m} matrix (a random W: relative distance {res:.2f} from "
        "{diag(-s L_1a, -l L_1a)}); for singular L_1a, B_a is singular but W Z2^-1 is invertible for almost "
        "every W; the gains must be fixed and W = B_a Z2 kept as a linear equality"
    )
    return PaperCheck(False, reason, "structural", 2 * m)


def reduced_class(L: np.ndarray) -> tuple[np.ndarray, list[int]]:
    """Principal submatrix of L_{1,a} on its touched followers plus one untouched one.

    The span S of these coordinates is invariant under L_{1,a} (and, doubled
    for [e; v], under A and B_a), so Theta-bar of the full class block
    restricted to S is Theta-bar of the reduced instance: infeasibility of the
    reduced instance implies infeasibility of the full one (Theta-bar < 0 on
    the whole space implies it on S).  The untouched follower keeps the
    kernel of L_{1,a} when the touched block alone is nonsingular.
    """
    L = np.asarray(L, dtype=float)
    m = L.shape[0]
    touched = sorted(set(np.flatnonzero(np.any(L != 0, axis=1))) | set(np.flatnonzero(np.any(L != 0, axis=0))))
    idx = [int(i) for i in touched]
    sub = L[np.ix_(idx, idx)]
    if np.linalg.matrix_rank(sub) == len(idx) and len(idx) < m:
        idx.append(next(i for i in range(m) if i not in touched))
        idx.sort()
        sub = L[np.ix_(idx, idx)]
    return sub, idx
