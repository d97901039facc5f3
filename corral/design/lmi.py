"""Delay-dependent Lyapunov-Krasovskii certificate for x' = -k sum_a L_a x(t - tau_a(t)).

The certificate is the reciprocally convex (Jensen) LMI of Park, Ko and Jeong
(Automatica 47(1), 2011) written for several delays with a common bound, in
its exponential form (weights e^{2 alpha (s - t)} as in E. Fridman,
*Introduction to Time-Delay Systems*, Birkhauser 2014), and restricted to the
row spaces of the class Laplacians (order 2 m + sum_a rank L_a).  Because of time scaling only the *normalised* problem with k = 1 is ever
solved::

    y' = -sum_a L_a y(s - rho_a(s)),  0 <= rho_a <= c = k*phi,
    |rho_a'| <= gamma,  decay rate nu = alpha / k,

see ``docs/design.md`` for the derivation.  Every matrix is at most m x m: the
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

__all__ = ["Certificate", "pick_solver", "factor_classes", "lmi_size", "certify", "verify", "lk_matrix", "build_problem"]

#: strictness margin of every matrix inequality (relative to the normalisation P >= I)
MARGIN = 1e-4
#: solver options: SCS is capped (a point that passes :func:`verify` is valid however it was found)
SOLVER_OPTIONS: dict[str, dict[str, object]] = {
    "SCS": {"max_iters": 4000, "eps_abs": 1e-6, "eps_rel": 1e-6},
    "CLARABEL": {},
}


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


def pick_solver(solver: str, lmi_dim: int) -> str:
    """Resolve ``"auto"``: Clarabel (interior point, robust near the boundary) up to order 60, SCS above.

    Clarabel's KKT system carries a dense block of size ~order^2/2 per PSD
    cone, so its cost grows like order^6; SCS needs one eigendecomposition of
    the order-n matrix per iteration.  Either way :func:`verify` decides.
    """
    if solver.upper() != "AUTO":
        return solver.upper()
    return "CLARABEL" if lmi_dim <= 60 else "SCS"


def _nonzero_classes(L_classes: Sequence[np.ndarray]) -> list[np.ndarray]:
    return [np.asarray(L, dtype=float) for L in L_classes if np.any(np.asarray(L) != 0.0)]


def factor_classes(L_classes: Sequence[np.ndarray], reduce: bool = True) -> list[tuple[np.ndarray, np.ndarray]]:
    """Factor every nonzero class Laplacian as L_a = U_a V_a'.

    Parameters
    ----------
    L_classes : sequence of (m, m) arrays
        Class Laplacians (zero classes are dropped).
    reduce : bool
        True: V_a is an orthonormal basis of the row space of L_a (rank r_a,
        from an SVD), so only z_a = V_a' x(t - tau_a) enters the LMI.  False:
        V_a = I, U_a = L_a (the plain, full-size certificate).

    Returns
    -------
    list of (U_a, V_a)
        (m, r_a) arrays with U_a @ V_a.T == L_a.
    """
    out = []
    for L in _nonzero_classes(L_classes):
        m = L.shape[0]
        if not reduce:
            out.append((L.copy(), np.eye(m)))
            continue
        u, s, vt = np.linalg.svd(L)
        r = int(np.sum(s > 1e-10 * max(s[0], 1e-300)))
        out.append((u[:, :r] * s[:r], vt[:r].T))
    return out


def lmi_size(m: int, ranks: Sequence[int], rate_bounded: bool = True) -> dict[str, int]:
    """Size of the LMI for m followers and classes of the given ranks.

    Parameters
    ----------
    m : int
        Number of followers (the kron I_d factor is already dropped).
    ranks : sequence of int
        r_a per class (use [m] * X for the unreduced certificate).
    rate_bounded : bool
        Whether the Q_a terms (gamma < 1) are present.

    Returns
    -------
    dict
        ``lmi_dim`` (order of the main LMI), ``n_lmis`` (number of matrix
        inequalities) and ``n_vars`` (scalar decision variables).
    """
    sym = lambda k: k * (k + 1) // 2  # noqa: E731
    n_vars = 2 * sym(m) + sum(sym(r) + r * r for r in ranks) + (sum(sym(r) for r in ranks) if rate_bounded else 0)
    return {
        "lmi_dim": 2 * m + int(sum(ranks)),
        "n_lmis": 3 + len(ranks) * (2 if rate_bounded else 1),
        "n_vars": int(n_vars),
    }


_CACHE: dict[tuple[object, ...], tuple[cp.Problem, dict[str, object], list[tuple[str, cp.Expression]]]] = {}


def build_problem(
    L_classes: Sequence[np.ndarray], c: float, gamma: float | None, nu: float = 0.0, reduce: bool = True
) -> tuple[cp.Problem, dict[str, object], list[tuple[str, cp.Expression]]]:
    """The cvxpy feasibility problem of the normalised certificate.

    The LMI vector is zeta = [x(t); z_1; ...; z_X; x(t - c)] with
    z_a = V_a' x(t - rho_a) (see :func:`factor_classes`), so the order is
    2 m + sum_a r_a; the derivative is x' = -sum_a U_a z_a.  The numbers
    c^2, e^{-2 nu c}, (1 - gamma) e^{-2 nu c} and 2 nu are cvxpy Parameters,
    so a bisection compiles the problem once (cached per graph).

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
    reduce : bool
        Use the rank-reduced coordinates z_a (default) or full x(t - rho_a).

    Returns
    -------
    problem, variables, checks
        ``checks`` lists (name, expression) pairs each required to be PSD.
    """
    Ls = _nonzero_classes(L_classes)
    rate = gamma is not None
    key = (tuple(L.tobytes() for L in Ls), Ls[0].shape, reduce, rate)
    if key not in _CACHE:
        _CACHE[key] = _build(Ls, reduce, rate)
    prob, variables, checks = _CACHE[key]
    w = math.exp(-2.0 * nu * c)
    par = variables["params"]
    par["c2"].value = c * c  # type: ignore[index]
    par["w"].value = w  # type: ignore[index]
    par["nu2"].value = 2.0 * nu  # type: ignore[index]
    if rate:
        assert gamma is not None
        par["wq"].value = (1.0 - gamma) * w  # type: ignore[index]
    return prob, variables, checks


def _build(
    Ls: list[np.ndarray], reduce: bool, rate: bool
) -> tuple[cp.Problem, dict[str, object], list[tuple[str, cp.Expression]]]:
    F = factor_classes(Ls, reduce)
    X = len(F)
    m = F[0][0].shape[0]
    rk = [U.shape[1] for U, _ in F]
    N = X + 2
    c2 = cp.Parameter(nonneg=True, name="c2")
    w = cp.Parameter(nonneg=True, name="w")
    wq = cp.Parameter(nonneg=True, name="wq")
    nu2 = cp.Parameter(nonneg=True, name="nu2")

    P = cp.Variable((m, m), symmetric=True, name="P")
    S = cp.Variable((m, m), symmetric=True, name="S")
    Q = [cp.Variable((r, r), symmetric=True, name=f"Q{a}") for a, r in enumerate(rk)] if rate else []
    R = [cp.Variable((r, r), symmetric=True, name=f"R{a}") for a, r in enumerate(rk)]
    S12 = [cp.Variable((r, r), name=f"S12_{a}") for a, r in enumerate(rk)]
    U = [Ua for Ua, _ in F]
    V = [Va for _, Va in F]
    VRV = [V[a] @ R[a] @ V[a].T for a in range(X)]
    Rsum = sum(VRV[1:], VRV[0])
    blk: dict[tuple[int, int], cp.Expression] = {}

    def add(i: int, j: int, term: cp.Expression) -> None:
        blk[(i, j)] = blk[(i, j)] + term if (i, j) in blk else term

    hh = N - 1
    add(0, 0, nu2 * P + S)
    add(hh, hh, -w * S)
    RU = [Rsum @ U[b] for b in range(X)]
    for a in range(X):
        ia = 1 + a
        add(0, ia, -(P @ U[a]) - w * (V[a] @ (S12[a] - R[a])))
        for b in range(a, X):
            add(ia, 1 + b, c2 * (U[a].T @ RU[b]))
        add(0, 0, -w * VRV[a])
        add(ia, ia, -w * (2.0 * R[a] - S12[a] - S12[a].T))
        add(hh, hh, -w * VRV[a])
        add(0, hh, w * (V[a] @ S12[a] @ V[a].T))
        add(ia, hh, -w * ((S12[a] - R[a]) @ V[a].T))
        if rate:
            add(0, 0, V[a] @ Q[a] @ V[a].T)
            add(ia, ia, -wq * Q[a])
    dims = [m] + rk + [m]
    rows = []
    for i in range(N):
        row = []
        for j in range(N):
            t = blk.get((i, j) if i <= j else (j, i))
            if t is None:
                row.append(np.zeros((dims[i], dims[j])))
            elif i == j:
                row.append((t + t.T) / 2.0)
            else:
                row.append(t if i < j else t.T)
        rows.append(row)
    Phi = cp.bmat(rows)
    n = sum(dims)
    checks: list[tuple[str, cp.Expression]] = [("P - I", P - np.eye(m)), ("-Phi", -Phi - MARGIN * np.eye(n)), ("S", S)]
    for a in range(X):
        checks.append((f"M{a}", cp.bmat([[R[a], S12[a]], [S12[a].T, R[a]]])))
        if rate:
            checks.append((f"Q{a}", Q[a]))
    cons = [expr >> 0 for _, expr in checks]
    prob = cp.Problem(cp.Minimize(0), cons)
    params = {"c2": c2, "w": w, "wq": wq, "nu2": nu2}
    variables: dict[str, object] = {"P": P, "S": S, "Q": Q, "R": R, "S12": S12, "params": params}
    return prob, variables, checks


def lk_matrix(
    L_classes: Sequence[np.ndarray],
    c: float,
    gamma: float | None,
    nu: float,
    mats: dict[str, object],
    reduce: bool = True,
) -> np.ndarray:
    """The matrix Phi of the certificate evaluated in numpy (dense selector form).

    An independent re-implementation of the block assembly of
    :func:`build_problem`, used for the a-posteriori check of solver output:
    zeta' Phi zeta bounds V' + 2 nu V along the normalised system.

    Parameters
    ----------
    L_classes : sequence of (m, m) arrays
        Class Laplacians.
    c, gamma, nu, reduce
        As in :func:`build_problem`.
    mats : dict
        ``P``, ``S`` (arrays), ``Q``, ``R``, ``S12`` (lists of r_a x r_a arrays).

    Returns
    -------
    ndarray
        Symmetric Phi of order 2 m + sum r_a.
    """
    F = factor_classes(L_classes, reduce)
    X = len(F)
    m = F[0][0].shape[0]
    dims = [m] + [U.shape[1] for U, _ in F] + [m]
    offs = np.concatenate([[0], np.cumsum(dims)])
    n = int(offs[-1])
    sel = []
    for i, k in enumerate(dims):
        E = np.zeros((k, n))
        E[:, offs[i] : offs[i + 1]] = np.eye(k)
        sel.append(E)
    e0, eh, ez = sel[0], sel[-1], sel[1:-1]
    Ac = sum(-F[a][0] @ ez[a] for a in range(X))
    w = math.exp(-2.0 * nu * c)
    P, S = np.asarray(mats["P"]), np.asarray(mats["S"])
    R = [np.asarray(r) for r in mats["R"]]  # type: ignore[attr-defined]
    S12 = [np.asarray(s) for s in mats["S12"]]  # type: ignore[attr-defined]
    Q = [np.asarray(q) for q in mats.get("Q", [])]  # type: ignore[attr-defined]
    Phi = e0.T @ P @ Ac
    Phi = Phi + Phi.T + 2.0 * nu * e0.T @ P @ e0 + e0.T @ S @ e0 - w * eh.T @ S @ eh
    Rsum = sum(F[a][1] @ R[a] @ F[a][1].T for a in range(X))
    Phi = Phi + c * c * Ac.T @ Rsum @ Ac
    for a in range(X):
        Va = F[a][1]
        Xi = np.vstack([Va.T @ e0 - ez[a], ez[a] - Va.T @ eh])
        Ma = np.block([[R[a], S12[a]], [S12[a].T, R[a]]])
        Phi = Phi - w * Xi.T @ Ma @ Xi
        if gamma is not None:
            Phi = Phi + e0.T @ Va @ Q[a] @ Va.T @ e0 - (1.0 - gamma) * w * ez[a].T @ Q[a] @ ez[a]
    return (Phi + Phi.T) / 2.0


def verify(
    L_classes: Sequence[np.ndarray],
    c: float,
    gamma: float | None,
    nu: float,
    mats: dict[str, object],
    reduce: bool = True,
) -> tuple[bool, float, dict[str, object]]:
    """Strict a-posteriori check of candidate Lyapunov matrices (numpy only).

    Tiny negative eigenvalues (solver round-off) of S, Q_a and the
    reciprocally convex matrices M_a are repaired by shifting S, Q_a, R_a by
    that amount, then P > 0 and Phi < 0 are re-checked strictly on the
    repaired matrices, so a ``True`` answer is a valid certificate up to the
    eigenvalue round-off of ``numpy.linalg.eigvalsh``.

    Returns
    -------
    ok, margin, repaired
        ``margin`` = min(lambda_min(P), -lambda_max(Phi)) / ||P||, after repair.
    """

    def sym(M: object) -> np.ndarray:
        A = np.asarray(M, dtype=float)
        return (A + A.T) / 2.0

    def lam(M: np.ndarray) -> float:
        return float(np.linalg.eigvalsh(sym(M)).min())

    P = sym(mats["P"])
    S = sym(mats["S"])
    S = S + max(0.0, -lam(S)) * np.eye(S.shape[0])
    R, S12 = [], []
    for r, s12 in zip(mats["R"], mats["S12"]):  # type: ignore[call-overload]
        r = sym(r)
        s12 = np.asarray(s12, dtype=float)
        R.append(r + max(0.0, -lam(np.block([[r, s12], [s12.T, r]]))) * np.eye(r.shape[0]))
        S12.append(s12)
    Q = []
    if gamma is not None:
        for q in mats["Q"]:  # type: ignore[attr-defined]
            q = sym(q)
            Q.append(q + max(0.0, -lam(q)) * np.eye(q.shape[0]))
    rep: dict[str, object] = {"P": P, "S": S, "R": R, "S12": S12, "Q": Q}
    Phi = lk_matrix(L_classes, c, gamma, nu, rep, reduce)
    scale = max(float(np.linalg.norm(P, 2)), 1e-300)
    margin = min(lam(P), -float(np.linalg.eigvalsh(Phi).max())) / scale
    return bool(margin > 1e-12 * Phi.shape[0]), margin, rep


def certify(
    L_classes: Sequence[np.ndarray],
    c: float,
    gamma: float | None,
    nu: float = 0.0,
    solver: str = "CLARABEL",
    reduce: bool = True,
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
        cvxpy solver name ("SCS", the fast default, or "CLARABEL").

    Returns
    -------
    Certificate
        ``feasible`` is True only when the numeric solution passes the strict
        numpy check of :func:`verify`; solver claims alone are never trusted.
    """
    if gamma is not None and not gamma < 1.0:
        return Certificate(False, c, gamma, nu, "gamma >= 1: the LK term with Q_a needs gamma < 1", -math.inf, 0.0)
    t0 = time.perf_counter()
    prob, variables, _checks = build_problem(L_classes, c, gamma, nu, reduce)
    try:
        opts = dict(SOLVER_OPTIONS.get(solver, {}))
        prob.solve(solver=solver, **opts)
        status = str(prob.status)
    except cp.SolverError as exc:  # pragma: no cover - solver crash
        status = f"solver error: {exc}"
    solve_s = time.perf_counter() - t0
    # any returned point is checked strictly below, so an early-stopped solve is still sound
    if variables["P"].value is None or variables["P"].value is None:  # type: ignore[attr-defined]
        return Certificate(False, c, gamma, nu, status, -math.inf, solve_s)
    mats = {
        "P": variables["P"].value,  # type: ignore[attr-defined]
        "S": variables["S"].value,  # type: ignore[attr-defined]
        "R": [v.value for v in variables["R"]],  # type: ignore[attr-defined]
        "S12": [v.value for v in variables["S12"]],  # type: ignore[attr-defined]
        "Q": [v.value for v in variables["Q"]],  # type: ignore[attr-defined]
    }
    ok, margin, rep = verify(L_classes, c, gamma, nu, mats, reduce)
    return Certificate(
        ok, c, gamma, nu, status if ok else f"{status}, rejected by the a-posteriori check (margin {margin:.1e})",
        margin, solve_s, {k: v for k, v in rep.items() if ok},  # type: ignore[misc]
    )
