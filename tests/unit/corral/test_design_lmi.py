"""The LK certificate: assembly, soundness, time scaling, reduction, closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from corral.design.lmi import build_problem, certify, factor_classes, lk_matrix, verify
from corral.design.search import max_product
from corral.design.spectral import lambert_rightmost

SCALAR = [np.array([[1.0]])]


def _chain_classes() -> list[np.ndarray]:
    # 4 followers: leader -> 1, 1 -> 2, 2 -> 3, leader -> 4, 3 -> 4; two classes, each singular
    La = np.zeros((4, 4))
    Lb = np.zeros((4, 4))
    La[0, 0] += 1  # leader -> 1
    La[2, 2] += 1; La[2, 1] -= 1  # 2 -> 3
    Lb[1, 1] += 1; Lb[1, 0] -= 1  # 1 -> 2
    Lb[3, 3] += 2; Lb[3, 2] -= 1  # leader -> 4, 3 -> 4
    return [La, Lb]


def test_factorisation() -> None:
    for L in _chain_classes():
        (U, V), = factor_classes([L])
        assert np.allclose(U @ V.T, L)
        assert U.shape[1] == np.linalg.matrix_rank(L) < L.shape[0]


@pytest.mark.parametrize("reduce", [True, False])
@pytest.mark.parametrize("gamma", [0.3, None])
def test_block_assembly_matches_dense(reduce: bool, gamma: float | None) -> None:
    """The cvxpy block Phi equals the independent numpy selector-form Phi for random matrices."""
    Ls = _chain_classes()
    c, nu = 0.37, 0.2
    prob, var, checks = build_problem(Ls, c, gamma, nu, reduce)
    rng = np.random.default_rng(1)

    def rnd(v):
        A = rng.standard_normal(v.shape)
        return (A + A.T) / 2 if v.is_symmetric() else A

    mats = {}
    for key in ("P", "S"):
        var[key].value = rnd(var[key])
        mats[key] = var[key].value
    for key in ("Q", "R", "S12"):
        for v in var[key]:
            v.value = rnd(v)
        mats[key] = [v.value for v in var[key]]
    phi_cvx = -dict(checks)["-Phi"].value - 1e-4 * np.eye(dict(checks)["-Phi"].shape[0])
    assert np.allclose(phi_cvx, lk_matrix(Ls, c, gamma, nu, mats, reduce), atol=1e-10)


def test_scalar_closed_form() -> None:
    """x' = -x(t - T) is stable iff T < pi/2: the certificate may be conservative, never wrong."""
    c_star, _, _ = max_product(SCALAR, 0.0, rtol=5e-3)
    assert 0.0 < c_star < math.pi / 2
    assert lambert_rightmost(1.0, c_star).real < 0.0
    assert not certify(SCALAR, math.pi / 2 * 1.01, 0.0).feasible
    # time-varying / rate-independent versions can only be harder
    c_tv, _, _ = max_product(SCALAR, 0.5, rtol=5e-3)
    c_ri, _, _ = max_product(SCALAR, None, rtol=5e-3)
    assert c_ri <= c_tv * (1 + 5e-3) <= c_star * (1 + 1e-2)


def test_time_scaling() -> None:
    """Only k*phi matters: the LMI built from k L_a at bound c/k decides like L_a at c."""
    Ls = _chain_classes()
    c1, _, _ = max_product(Ls, 0.2, rtol=1e-2)
    hi = c1 * 1.03  # above the final bracket [c1, c1 (1 + rtol)]: not certified
    assert certify(Ls, c1, 0.2).feasible and not certify(Ls, hi, 0.2).feasible
    for k in (0.3, 2.5):
        kL = [k * L for L in Ls]
        assert certify(kL, c1 / k, 0.2).feasible
        assert not certify(kL, hi / k, 0.2).feasible


def test_reduction_loses_little() -> None:
    """The rank-reduced certificate is a restriction of the full one and as good here."""
    Ls = _chain_classes()
    red, _, _ = max_product(Ls, 0.2, rtol=5e-3, reduce=True)
    full, _, _ = max_product(Ls, 0.2, rtol=5e-3, reduce=False)
    assert red <= full * (1 + 1e-2)
    assert red >= 0.95 * full


def test_verify_rejects_wrong_certificates() -> None:
    """A certificate found at c does not pass the strict check at a much larger delay or decay."""
    Ls = _chain_classes()
    cert = certify(Ls, 0.2, 0.2)
    assert cert.feasible and cert.min_margin > 0
    ok, _, _ = verify(Ls, 0.2, 0.2, 0.0, cert.matrices)
    assert ok
    assert not verify(Ls, 5.0, 0.2, 0.0, cert.matrices)[0]
    assert not verify(Ls, 0.2, 0.2, 50.0, cert.matrices)[0]
    bad = dict(cert.matrices)
    bad["P"] = -bad["P"]
    assert not verify(Ls, 0.2, 0.2, 0.0, bad)[0]


def test_pick_solver() -> None:
    from corral.design.lmi import pick_solver

    assert pick_solver("auto", 40) == "CLARABEL"
    assert pick_solver("auto", 75) == "SCS"
    assert pick_solver("scs", 10) == "SCS"


def test_scs_agrees_with_clarabel_away_from_the_boundary() -> None:
    Ls = _chain_classes()
    for c in (0.1, 0.25):
        assert certify(Ls, c, 0.2, solver="SCS").feasible == certify(Ls, c, 0.2, solver="CLARABEL").feasible
