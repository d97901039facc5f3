"""``corral design`` as a pure function: scenario in, JSON-ready report out.

Pipeline (docs/design.md):

1. phi, gamma of the delay classes (interval bound + sampling cross-check);
2. the paper's printed conditions, each with the reason it fails;
3. the reduced certificate: (22) is a cascade of two copies of
   x' = -k sum_a L_{1,a} x(t - T_a), k in {sigma, lambda}; by time scaling
   both are the normalised problem with delay bound k*phi, so one bisection
   gives c* (largest certified k*phi) and max_phi = c* / max(sigma, lambda);
4. recommended gains sigma = lambda = c* / (s phi): the largest gains whose
   certified delay margin is s times the scenario's phi (s = safety factor),
   with their certified exponential decay rate.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from netem.schedule import DelaySchedule
from plant.graph import Graph, build_graph
from wire.expr import Expr
from wire.scenario import Scenario

from . import paper
from .delays import DelayBounds, delay_bounds
from .lmi import certify, factor_classes, lmi_size, pick_solver
from .search import max_decay, max_product
from .simulate import delay_grid, simulate_error_system

__all__ = ["design", "leader_residual", "paper_conditions"]


def leader_residual(
    sc: Scenario, graph: Graph, sigma: float, lam: float, t_end: float = 200.0, dt: float = 0.02
) -> dict[str, float]:
    """Simulate (22) from E(0) = 0 with the leaders' acceleration input H(t).

    Returns
    -------
    dict
        ``sup_H`` (max |H(t)|), ``residual`` (max of |e(t)|, all followers and
        axes stacked, over the last 20 % of the run) and ``t_end``.
    """
    n_steps = int(round(t_end / dt))
    ts = np.arange(n_steps + 1) * dt
    exprs = [[Expr(p) for p in ld.position] for ld in sc.leader]
    qdd = np.array([[[e.jet(float(t))[2] for e in row] for row in exprs] for t in ts])  # (T, n, d)
    Wc = np.linalg.solve(graph.L1, graph.L2)  # L1^-1 L2
    H = np.einsum("ij,tjd->tid", Wc, qdd)
    scheds = [
        DelaySchedule(Expr(dc.delay_s), dc.noise_s, dc.noise_rate, sc.run.seed, ci) for ci, dc in enumerate(sc.delay_class)
    ]
    delays = delay_grid(scheds, t_end, dt)
    m, d = graph.m, qdd.shape[2]
    res = simulate_error_system(graph.L1_classes, sigma, lam, delays, dt, np.zeros((m, d)), np.zeros((m, d)), H, 1)
    tail = res.tail()
    return {"sup_H": float(np.sqrt((H**2).sum(axis=2)).max()), "residual": tail, "t_end": t_end}


def paper_conditions(
    sc: Scenario, graph: Graph, sigma: float, lam: float, bounds: DelayBounds, residual: bool = True
) -> dict[str, dict[str, Any]]:
    """Run every printed condition of Theorem 1 / Appendix A; ``{name: {feasible, reason, ...}}``."""
    X = len(graph.L1_classes)
    phi, gamma = max(bounds.phi, 1e-9), bounds.gamma
    out: dict[str, dict[str, Any]] = {}
    g = paper.gamma_bar(X, gamma, phi)
    out["Gamma_bar (Appendix A, Q1=P1, Q2=P2)"] = {"feasible": g.feasible, "reason": g.reason, "lmi_dim": g.size}
    p = paper.pi_bar(X, gamma, phi, sigma, lam)
    out["Pi_bar (33)"] = {"feasible": p.feasible, "reason": p.reason, "lmi_dim": p.size}
    singular = [i for i, L in enumerate(graph.L1_classes) if np.linalg.matrix_rank(L) < graph.m]
    if singular:
        best = min(singular, key=lambda i: paper.reduced_class(graph.L1_classes[i])[0].shape[0])
        sub, idx = paper.reduced_class(graph.L1_classes[best])
        t = paper.theta_bar(sub, sigma, lam, X, gamma, phi)
        name = sc.delay_class[best].name or f"class{best}"
        reason = f"class {name} (block on followers {[graph.follower_ids[i] for i in idx]}): {t.reason}"
    else:
        t = paper.theta_bar(graph.L1_classes[0], sigma, lam, X, gamma, phi)
        reason = t.reason
    out["Theta_bar (31), Q1, Q2 free"] = {
        "feasible": t.feasible,
        "reason": reason,
        "singular_classes": [sc.delay_class[i].name or f"class{i}" for i in singular],
        "lmi_dim": t.size,
    }
    w = paper.w_structure(graph.L1_classes)
    out["W = B_a Z2 (Appendix A)"] = {"feasible": w.feasible, "reason": w.reason}
    entry: dict[str, Any] = {"feasible": False}
    if residual:
        r = leader_residual(sc, graph, sigma, lam)
        entry.update(r)
        entry["reason"] = (
            f"H(t) is an exogenous input (sup |H| = {r['sup_H']:.2e}); E = 0 is no equilibrium, so V' < 0 for all H "
            f"is impossible: (22) from E(0) = 0 keeps |e| = {r['residual']:.2e} after {r['t_end']:.0f} s; "
            "the certificate gives input-to-state stability instead"
        )
    else:
        entry["reason"] = "H(t) is an exogenous input: V' < 0 for every H cannot hold; ISS instead"
    out["V' < 0 with H(t) (Theorem 1)"] = entry
    return out


def design(
    sc: Scenario,
    sigma: float | None = None,
    lam: float | None = None,
    safety_factor: float = 2.0,
    rate_independent: bool = False,
    run_paper: bool = True,
    rtol: float = 1e-2,
    solver: str = "auto",
) -> dict[str, Any]:
    """Certify a scenario's gains and recommend gains; a JSON-ready dict.

    Parameters
    ----------
    sc : Scenario
        Validated scenario.
    sigma, lam : float, optional
        Override the scenario's [control] gains.
    safety_factor : float
        s of the recommendation: recommended max_phi = s * phi.
    rate_independent : bool
        Use the certificate without the delay-rate terms (valid for any
        |T_a'|, e.g. sample-and-hold sawtooth delays); automatic when gamma >= 1.
    run_paper : bool
        Also run the paper's printed conditions.
    rtol : float
        Relative tolerance of the bisection on c = k*phi.
    solver : str
        cvxpy solver for the certificate ("auto": Clarabel up to LMI order
        60, SCS above, see :func:`corral.design.lmi.pick_solver`).
    """
    t_start = time.perf_counter()
    sigma = float(sc.control.sigma if sigma is None else sigma)
    lam = float(sc.control.lam if lam is None else lam)
    graph = build_graph(sc)
    b = delay_bounds(sc)
    phi, gamma = b.phi, b.gamma
    g_used: float | None = None if (rate_independent or gamma >= 1.0) else gamma
    Ls = [L for L in graph.L1_classes if np.any(L != 0)]
    ranks = [U.shape[1] for U, _ in factor_classes(Ls)]
    solver = pick_solver(solver, lmi_size(graph.m, ranks)["lmi_dim"])
    kmax = max(sigma, lam)
    c_own = kmax * phi
    t0 = time.perf_counter()
    direct = certify(Ls, c_own, g_used, 0.0, solver)  # includes the one-off cvxpy compilation
    certify_s = time.perf_counter() - t0
    c_star, n1, s1 = max_product(Ls, g_used, 0.0, rtol=rtol, solver=solver)
    certified = bool(direct.feasible or c_own <= c_star)
    gains = {
        "sigma": sigma,
        "lambda": lam,
        "certified": certified,
        "max_phi": c_star / kmax if math.isfinite(c_star) else math.inf,
        "k_phi": c_own,
        "direct_solve": {"feasible": direct.feasible, "status": direct.status, "margin": direct.min_margin,
                         "solve_s": certify_s},
    }
    solve_s = s1 + direct.solve_s
    n_solves = n1 + 1
    rec: dict[str, Any]
    if phi > 0.0 and math.isfinite(c_star) and c_star > 0.0:
        k = c_star / (safety_factor * phi)
        nu, n2, s2 = max_decay(Ls, k * phi, g_used, rtol=max(5e-2, rtol), solver=solver)
        solve_s += s2
        n_solves += n2
        rec = {
            "sigma": k,
            "lambda": k,
            "max_phi": c_star / k,
            "safety_factor": safety_factor,
            "alpha": k * nu,
            "criterion": "largest sigma = lambda whose certified delay margin is safety_factor * phi",
        }
    else:
        rec = {"sigma": None, "lambda": None, "max_phi": None, "safety_factor": safety_factor, "alpha": None,
               "criterion": "no delay (phi = 0) or nothing certified: no recommendation"}
    out: dict[str, Any] = {
        "scenario": sc.name,
        "followers": graph.m,
        "delay_classes": len(sc.delay_class),
        "phi": phi,
        "gamma": gamma,
        "phi_sampled": b.phi_sampled,
        "gamma_sampled": b.gamma_sampled,
        "classes": [
            {"name": c.name, "phi": c.phi, "gamma": c.gamma, "phi_sampled": c.phi_sampled, "gamma_sampled": c.gamma_sampled}
            for c in b.classes
        ],
        "paper_conditions": paper_conditions(sc, graph, sigma, lam, b) if run_paper else {},
        "certificate": {
            "method": "Park-Ko-Jeong reciprocally convex LK (Jensen), rank-reduced, normalised k = 1",
            "rate_bound": g_used,
            "c_star": c_star,
            "lmi": lmi_size(graph.m, ranks, g_used is not None),
            "n_solves": n_solves,
            "solver": solver,
        },
        "gains": gains,
        "recommended": rec,
        "solve_s": solve_s,
    }
    out["wall_s"] = time.perf_counter() - t_start
    return out
