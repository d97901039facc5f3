"""plant.sv2: the closed-form 2 x 2 singular values against LAPACK's."""

from __future__ import annotations

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from plant.sv2 import singular_values

finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)


@settings(max_examples=300, deadline=None)
@given(arrays(np.float64, (7, 2, 2), elements=finite))
# equal singular values: the quotient |det| / s_max rounded one step above s_max (found by Hypothesis)
@example(np.array([[[-1.1, 1.0], [1.0, 1.1]]] * 7))
def test_the_closed_form_agrees_with_lapack(a: np.ndarray) -> None:
    ours = singular_values(a)
    ref = np.linalg.svd(a, compute_uv=False)
    scale = np.maximum(ref[:, :1], 1e-300)
    assert np.all(ours[:, 0] >= ours[:, 1]) and np.all(ours >= 0)
    assert np.allclose(ours / scale, ref / scale, rtol=0, atol=1e-9)


def test_near_singular_and_special_matrices() -> None:
    eps = 1e-9
    a = np.array([[[1.0, 1.0], [1.0, 1.0 + eps]],  # nearly rank one: s_min ~ eps / 2, by the quotient
                  [[0.0, 0.0], [0.0, 0.0]],
                  [[3.0, 0.0], [0.0, -5.0]],
                  [[0.0, 2.0], [-2.0, 0.0]]])  # a scaled rotation: both singular values 2
    s = singular_values(a)
    ref = np.linalg.svd(a, compute_uv=False)
    assert abs(s[0, 1] - ref[0, 1]) < 1e-15 + 1e-6 * ref[0, 1]
    assert np.array_equal(s[1], [0.0, 0.0])
    assert np.allclose(s[2:], ref[2:], rtol=1e-15, atol=0)


def test_other_sizes_go_to_lapack() -> None:
    a = np.random.default_rng(0).normal(size=(4, 3, 3))
    assert np.allclose(singular_values(a), np.linalg.svd(a, compute_uv=False))
