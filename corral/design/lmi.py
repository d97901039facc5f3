"""Delay-dependent Lyapunov-Krasovskii certificate for x' = -k sum_a L_a x(t - tau_a(t)).

The certificate is the reciprocally convex (Jensen) LMI of Park, Ko and Jeong
(Automatica 47(1), 2011) written for several delays with a common bound, in
its exponential form (weights e^{2 alpha (s - t)}, Fridman 2014, Sec. 4.1).
Because of time scaling only the *normalised* problem with k = 1 is ever
solved::

    y' = -sum_a L_a y(s - rho_a(s)),  0 <= rho_a <= c = k*phi,
    |rho_a'| <= gamma,  decay rate nu = alpha / k,

see ``docs/design.md`` for the derivation.  Every matrix is m x m: the
``kron I_d`` factor of the swarm drops out (block-diagonal Lyapunov matrices
``P kron I_d`` certify the d decoupled copies).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Sequence

import cvxpy as cp
import numpy as np

__all__ = ["Certificate", "lmi_size", "certify", "max_product", "max_decay", "build_problem"]

#: strictness margin of every matrix inequality (relative to the normalisation P >= I)
MARGIN = 1e-6


@dataclass(frozen=True)
class Certificate:
    """Outcome of one LMI feasibility test.

    Attributes
    ----------
    feasible : bool
        True only if the solver reported a solution *and* the returned matrices
        pass an independent eigenvalue check (strict inequalities, numpy).
    c : float
        Normalised delay bound k*phi tested.
    gamma : float or None
        Rate bound tested (None: rate-independent variant, Q_a = 0).
    nu : float
        Normalised decay rate alpha/k tested.
    status : str
        Solver status or the reason of a failed a-posteriori check.
    min_margin : float
        Smallest margin of the a-posteriori check (> 0 when feasible).
    solve_s : float
        Wall time of the solve.
    matrices : dict
        The Lyapunov matrices found (empty when infeasible).
    """

    feasible: bool
    c: float
    gamma: float | None
    nu: float
    status: str
    min_margin: float
    solve_s: float
    matrices: dict[str, np.ndarray] = field(default_factory=dict, repr=False)


def _nonzero_classes(L_classes: Sequence[np.ndarray]) -> list[np.ndarray]:
    return [np.asarray(L, dtype=float) for L in L_classes if np.any(np.asarray(L) != 0.0)]


def lmi_size(m: int, n_classes: int, rate_bounded: bool = True) -> dict[str, int]:
    """Size of the LMI for m followers and ``n_classes`` delay classes.

    Returns
    -------
    dict
        ``lmi_dim`` (order of the main LMI), ``n_blocks`` (number of matrix
        inequalities) and ``n_vars`` (scalar decision variables).
    """
    sym = m * (m + 1) // 2
    n_sym = 2 + (n_classes if rate_bounded else 0) + n_classes  # P, S, Q_a, R_a
    return {
        "lmi_dim": (n_classes + 2) * m,
        "n_blocks": 2 + n_classes + 1 + (n_classes if rate_bounded else 0),
        "n_vars": n_sym * sym + n_classes * m * m,
    }


def build_problem(
    L_classes: Sequence[np.ndarray], c: float, gamma: float | None, nu: float = 0.0
) -> tuple[cp.Problem, dict[str, object], list[tuple[str, cp.Expression]]]:
    """The cvxpy feasibility problem of the normalised certificate.

    Parameters
    ----------
    L_classes : sequence of (m, m) arrays
        Class Laplacians L_{1,a} (zero classes are dropped); A_a = -L_a.
    c : float
        Delay bound of the normalised system (k * phi), >= 0.
    gamma : float or None
        Upper bound of d rho_a/ds (< 1); None drops the Q_a terms, giving a
        certificate valid for arbitrarily fast-varying delays.
    nu : float
        Exponential decay rate to certify (normalised time), >= 0.

    Returns
    -------
    problem, variables, checks
        ``checks`` lists (name, expression) pairs that must be PSD/NSD for the
        a-posteriori verification: each expression is required to be >= 0.
    """
    Ls = _nonzero_classes(L_classes)
    X = len(Ls)
    m = Ls[0].shape[0]
    N = X + 2  # blocks: x(t), x(t - tau_a) for each a, x(t - h)
    I = np.eye(m)

    def e(i: int) -> np.ndarray:
        E = np.zeros((m, N * m))
        E[:, i * m : (i + 1) * m] = I
        return E

    e0, eh = e(0), e(N - 1)
    ea = [e(1 + a) for a in range(X)]
    Ac = sum((-L) @ ea[a] for a, L in enumerate(Ls))  # x'(t) = Ac zeta
    w = math.exp(-2.0 * nu * c)
    rate = gamma is not None

    P = cp.Variable((m, m), symmetric=True, name="P")
    S = cp.Variable((m, m), symmetric=True, name="S")
    Q = [cp.Variable((m, m), symmetric=True, name=f"Q{a}") for a in range(X)] if rate else []
    R = [cp.Variable((m, m), symmetric=True, name=f"R{a}") for a in range(X)]
    S12 = [cp.Variable((m, m), name=f"S12_{a}") for a in range(X)]

    def quad(M: cp.Expression, left: np.ndarray, right: np.ndarray | None = None) -> cp.Expression:
        r = left if right is None else right
        return left.T @ M @ r

    PAc = quad(P, e0, Ac)
    Phi = PAc + PAc.T + 2.0 * nu * quad(P, e0) + quad(S, e0) - w * quad(S, eh)
    for a in range(X):
        Xi = np.vstack([e0 - ea[a], ea[a] - eh])
        Ma = cp.bmat([[R[a], S12[a]], [S12[a].T, R[a]]])
        Phi = Phi + c * c * quad(R[a], Ac) - w * (Xi.T @ Ma @ Xi)
        if rate:
            assert gamma is not None
            Phi = Phi + quad(Q[a], e0) - (1.0 - gamma) * w * quad(Q[a], ea[a])
    Phi = (Phi + Phi.T) / 2.0
    eps = MARGIN
    checks: list[tuple[str, cp.Expression]] = [("P - I", P - I), ("-Phi", -Phi - eps * np.eye(N * m)), ("S", S)]
    for a in range(X):
        Ma = cp.bmat([[R[a], S12[a]], [S12[a].T, R[a]]])
        checks.append((f"M{a}", (Ma + Ma.T) / 2.0))
        if rate:
            checks.append((f"Q{a}", Q[a]))
    cons = [expr >> 0 for _, expr in checks]
    prob = cp.Problem(cp.Minimize(0), cons)
    variables: dict[str, object] = {"P": P, "S": S, "Q": Q, "R": R, "S12": S12}
    return prob, variables, checks


def certify(
    L_classes: Sequence[np.ndarray],
    c: float,
    gamma: float | None,
    nu: float = 0.0,
    solver: str = "CLARABEL",
) -> Certificate:
    """Test the normalised certificate at delay bound ``c`` (= k*phi).

    Parameters
    ----------
    L_classes : sequence of (m, m) arrays
        Class Laplacians L_{1,a}.
    c : float
        Normalised delay bound k * phi.
    gamma : float or None
        Delay-rate bound (< 1), or None for the rate-independent variant.
    nu : float
        Normalised decay rate alpha / k.
    solver : str
        cvxpy solver name ("CLARABEL" or "SCS").

    Returns
    -------
    Certificate
        ``feasible`` is True only when the numeric solution passes a strict
        eigenvalue check of every inequality.
    """
    if gamma is not None and not gamma < 1.0:
        return Certificate(False, c, gamma, nu, "gamma >= 1: the LK term with Q_a needs gamma < 1", -math.inf, 0.0)
    t0 = time.perf_counter()
    prob, variables, checks = build_problem(L_classes, c, gamma, nu)
    try:
        prob.solve(solver=solver)
        status = str(prob.status)
    except cp.SolverError as exc:  # pragma: no cover - solver crash
        status = f"solver error: {exc}"
    solve_s = time.perf_counter() - t0
    if status not in ("optimal", "optimal_inaccurate"):
        return Certificate(False, c, gamma, nu, status, -math.inf, solve_s)
    margin = math.inf
    for _name, expr in checks:
        val = np.asarray(expr.value, dtype=float)
        margin = min(margin, float(np.linalg.eigvalsh((val + val.T) / 2.0).min()))
    feasible = margin > -1e-9 * MARGIN and status == "optimal"
    # the -Phi check already contains the margin eps; a tiny negative value means Phi <= -eps/2 < 0
    mats: dict[str, np.ndarray] = {}
    if feasible:
        mats = {"P": np.asarray(variables["P"].value), "S": np.asarray(variables["S"].value)}  # type: ignore[attr-defined]
    return Certificate(
        feasible, c, gamma, nu, status if feasible else f"{status}; a-posteriori check failed ({margin:.2e})",
        margin, solve_s, mats,
    )


def max_product(
    L_classes: Sequence[np.ndarray],
    gamma: float | None,
    nu: float = 0.0,
    rtol: float = 1e-3,
    c_hi: float | None = None,
    solver: str = "CLARABEL",
) -> tuple[float, int, float]:
    """Largest certified normalised delay c* = k*phi (bisection).

    Parameters
    ----------
    L_classes : sequence of (m, m) arrays
        Class Laplacians.
    gamma : float or None
        Delay-rate bound.
    nu : float
        Normalised decay rate to certify.
    rtol : float
        Relative width of the final bracket.
    c_hi : float, optional
        Initial upper bracket; doubled until infeasible.
    solver : str
        cvxpy solver.

    Returns
    -------
    c_star, n_solves, solve_s
        c_star is the lower end of the final bracket (certified), 0.0 when
        not even c -> 0 is certified.
    """
    n = 0
    total = 0.0
    Ls = _nonzero_classes(L_classes)
    if c_hi is None:
        rho = max(abs(np.linalg.eigvals(sum(Ls))).max(), 1e-12)
        c_hi = 1.0 / rho  # for a scalar loop the exact bound is pi/2 / rho
    lo, hi = 0.0, float(c_hi)
    while True:
        cert = certify(Ls, hi, gamma, nu, solver)
        n += 1
        total += cert.solve_s
        if not cert.feasible:
            break
        lo, hi = hi, 2.0 * hi
        if hi > 1e6:
            return math.inf, n, total
    if lo == 0.0:
        cert = certify(Ls, 1e-6 * hi, gamma, nu, solver)
        n += 1
        total += cert.solve_s
        if not cert.feasible:
            return 0.0, n, total
        lo = 1e-6 * hi
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        cert = certify(Ls, mid, gamma, nu, solver)
        n += 1
        total += cert.solve_s
        if cert.feasible:
            lo = mid
        else:
            hi = mid
    return lo, n, total


def max_decay(
    L_classes: Sequence[np.ndarray],
    c: float,
    gamma: float | None,
    rtol: float = 1e-2,
    solver: str = "CLARABEL",
) -> tuple[float, int, float]:
    """Largest certified normalised decay rate nu* = alpha/k at delay bound c (bisection).

    Returns
    -------
    nu_star, n_solves, solve_s
        nu_star = 0.0 when even nu = 0 fails; multiply by k for alpha in 1/s.
    """
    Ls = _nonzero_classes(L_classes)
    total = 0.0
    cert = certify(Ls, c, gamma, 0.0, solver)
    n = 1
    total += cert.solve_s
    if not cert.feasible:
        return 0.0, n, total
    # without delay the decay rate of y' = -L y is min Re eig(L): an upper bracket
    hi = float(np.linalg.eigvals(sum(Ls)).real.min())
    lo = 0.0
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        cert = certify(Ls, c, gamma, mid, solver)
        n += 1
        total += cert.solve_s
        if cert.feasible:
            lo = mid
        else:
            hi = mid
    return lo, n, total
