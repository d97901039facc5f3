"""The known box's grid: every combination of evenly spaced values, flat axes once."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from plant.params import box_grid


@pytest.mark.parametrize("points", [2, 3, 5])
def test_the_box_grid_is_every_combination_of_evenly_spaced_values(points: int) -> None:
    box = np.array([[0.5, 2.0], [-1.0, 1.0], [3.0, 7.0]])
    grid = box_grid(box, points)
    # an independent enumeration: nested loops over hand-spaced values
    vals = [[lo + (hi - lo) * k / (points - 1) for k in range(points)] for lo, hi in box]
    want = np.array(list(itertools.product(*vals)))
    assert grid.shape == (points**3, 3)
    np.testing.assert_allclose(grid, want, rtol=0, atol=1e-15)


def test_a_flat_axis_gives_its_one_value() -> None:
    grid = box_grid(np.array([[1.0, 2.0], [4.0, 4.0]]), 3)
    np.testing.assert_array_equal(grid, [[1.0, 4.0], [1.5, 4.0], [2.0, 4.0]])
