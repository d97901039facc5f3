"""The scenario loader's rules at their edges, part 2 (written for the survivors of a mutation run
of ``wire.scenario``, docs/testing.md): the run's period and length, the parameter box on a
determinant of exactly 0, an empty follower list, the pairwise radius below 1, the paths'
finiteness check over the run and the time it names, strict typing, the key an unknown field is
reported under, and the default source name.  Each expectation comes from the contract (the
module docstrings, docs/testing.md's limits, Property 2, the message form ``file: key: reason``),
not from the loader's constants."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_scenario import small  # the small two-follower scenario of the first part

from plant.models import Planar2
from wire.bounds import _grid
from wire.scenario import ScenarioError, loads_scenario


def _error(text: str) -> str:
    with pytest.raises(ScenarioError) as info:
        loads_scenario(text, "x.toml")
    msg = str(info.value)
    assert "\n" not in msg
    return msg


@pytest.mark.parametrize("period, reason", [
    ("0.0", "must be > 0, got 0.0"),
    ("-0.02", "must be > 0, got -0.02"),
    ("nan", "must be finite, got nan"),
    ("inf", "must be finite, got inf"),
])
def test_the_control_period_must_be_a_positive_number(period: str, reason: str) -> None:
    text = small(sub=("control_period_s = 0.02", f"control_period_s = {period}"))
    assert _error(text) == f"x.toml: run.control_period_s: {reason}"


@pytest.mark.parametrize("duration, period", [
    ("0.02", "0.02"),  # one period: not longer than the run
    ("1e7", "0.02"),  # the longest run (docs/testing.md: 1e7 s)
    # exactly 1e9 ticks (the most a run may have): 2^-20 s is exact, and 1e9 * 2^-20 too
    (repr(1e9 * 2.0**-20), repr(2.0**-20)),
])
def test_runs_on_the_limits_load(duration: str, period: str) -> None:
    if duration != "1e7":
        assert float(duration) / float(period) in (1.0, 1e9)
    text = small(sub=("duration_s = 10.0\ncontrol_period_s = 0.02", f"duration_s = {duration}\ncontrol_period_s = {period}"))
    sc = loads_scenario(text, "x.toml")
    assert sc.run.duration_s == float(duration) and sc.run.control_period_s == float(period)


def test_a_box_with_a_point_mass_of_negative_mass_is_refused() -> None:
    """The point mass's inertia is m I: positive definite iff m > 0 (a negative m squared is not)."""
    msg = _error(small(model="param_bounds = [[-0.5, 2.0], [0.0, 0.0], [-1.0, 1.0]]"))
    assert msg.startswith("x.toml: model.param_bounds: the box contains [-0.5, ")
    assert msg.endswith("whose inertia is not positive definite (Property 2)")


def test_a_box_whose_smallest_det_m_is_exactly_zero_is_refused() -> None:
    """Property 2 asks for M > 0: a corner where det M(q) reaches 0 (a singular M) is not allowed.
    a3 = 1, a1 in [2, 3], a2 in [0, 1]: det M = a3 (a1 - a3) - a2^2 cos^2 q2 is 0 at a1 = 2, a2 = 1,
    cos q2 = 1 and positive at every other corner (checked here on the matrix)."""
    arm, q = Planar2(), np.array([0.0, 0.0])
    corners = [(a1, a2, 1.0) for a1 in (2.0, 3.0) for a2 in (0.0, 1.0)]
    dets = {c: np.linalg.det(arm.M(q, np.array(c))) for c in corners}
    assert abs(dets[(2.0, 1.0, 1.0)]) < 1e-12
    assert all(v > 0.5 for c, v in dets.items() if c != (2.0, 1.0, 1.0))
    text = small(model="param_bounds = [[2.0, 3.0], [0.0, 1.0], [1.0, 1.0]]")
    text = text.replace('kind = "pointmass"', 'kind = "planar2"')
    text = text.replace("true_params = [1.0, 0.0, 0.0]", "true_params = [2.5, 0.5, 1.0]")
    text = text.replace("nominal_params = [1.0, 0.0, 0.0]", "nominal_params = [2.5, 0.5, 1.0]")
    assert _error(text) == ("x.toml: model.param_bounds: the box contains [2.0, 1.0, 1.0], whose inertia is not "
                            "positive definite (Property 2)")


def test_a_scenario_without_followers_is_refused() -> None:
    text = small()
    start = text.index("[[follower]]")
    end = text.index("[[delay_class]]")
    text = "follower = []\n" + text[:start] + text[end:]
    assert _error(text) == "x.toml: follower: at least one follower is required"


def test_a_bad_leader_expression_names_the_file_and_the_key() -> None:
    msg = _error(small(sub=('position = ["t", "0"]', 'position = ["t", "q"]')))
    assert msg.startswith("x.toml: leader[0].position[1]: bad expression 'q': ")


def _obstacle(path: str, duration: str = "10.0") -> str:
    return small(sub=("duration_s = 10.0", f"duration_s = {duration}"),
                 tail=f'[[obstacle]]\nid = 9\nposition = ["{path}", "5"]\nradius = 1.0')


def test_a_path_is_checked_over_the_run_and_no_further() -> None:
    """exp(exp(exp(t/10))) leaves float64 when t/10 > ln(ln(ln(DBL_MAX))) = 1.88, t > 18.8 s (its
    derivatives a little earlier, still after 10 s): a valid path of a 10 s run, not of a 30 s one."""
    t_overflow = 10.0 * math.log(math.log(math.log(np.finfo(float).max)))
    assert 18.0 < t_overflow < 19.0
    loads_scenario(_obstacle("exp(exp(exp(t/10)))"), "x.toml")
    assert _error(_obstacle("exp(exp(exp(t/10)))", "30.0")).startswith(
        "x.toml: obstacle[0].position[0]: 'exp(exp(exp(t/10)))' is not finite at t = ")


def test_a_path_that_overflows_only_at_the_start_is_refused_at_t_0() -> None:
    """exp(exp(exp(2 - t))) is infinite for t < 2 - ln(ln(ln(DBL_MAX))) = 0.12 s only (its
    derivatives up to a little later, far before 1 s)."""
    assert 0.1 < 2.0 - math.log(math.log(math.log(np.finfo(float).max))) < 0.15
    assert _error(_obstacle("exp(exp(exp(2 - t)))")) == (
        "x.toml: obstacle[0].position[0]: 'exp(exp(exp(2 - t)))' is not finite at t = 0 (overflow)")


@pytest.mark.parametrize("duration", ["10.0", "1000.0"])
def test_a_pole_on_the_assumption_2_grid_is_found_and_its_time_named(duration: str) -> None:
    """The paths are checked on the grid of wire.bounds (where Assumption 2 is checked): a pole
    1/(t - p) at a point p of that grid past its middle is named at t = p; one halfway between two
    points of it is not seen (the check is on the grid, as its docstring says)."""
    ts = _grid(float(duration))
    i = len(ts) // 2 + 13
    p = float(ts[i])
    path = f"1/(t - {p!r})"
    assert _error(_obstacle(path, duration)) == (
        f"x.toml: obstacle[0].position[0]: {path!r} is not finite at t = {p:g} (overflow)")
    mid = float(ts[i] + ts[i + 1]) / 2
    loads_scenario(_obstacle(f"1/(t - {mid!r})", duration), "x.toml")


def test_a_pole_between_the_two_points_of_a_one_period_run_is_not_seen() -> None:
    """A run of one period: its grid is its two ends, so a pole at the midpoint is not on it."""
    text = small(sub=("duration_s = 10.0", "duration_s = 0.02"),
                 tail='[[obstacle]]\nid = 9\nposition = ["1/(t - 0.01)", "5"]\nradius = 1.0')
    assert list(_grid(0.02)) == [0.0, 0.02]
    loads_scenario(text, "x.toml")


@pytest.mark.parametrize("old, new, message", [
    ("duration_s = 10.0", 'duration_s = "10.0"', "run.duration_s: Expected `float`, got `str`"),
    ("[run]", "[run]\nplant_substeps = 2.0", "run.plant_substeps: Expected `int`, got `float`"),
    ("[run]", '[run]\nseed = "1"', "run.seed: Expected `int`, got `str`"),
])
def test_types_are_strict_no_number_is_read_from_a_string(old: str, new: str, message: str) -> None:
    """Typed boundaries: a number written as a string (or an int as a float) is refused, not converted."""
    assert _error(small(sub=(old, new))) == f"x.toml: {message}"


def test_an_unknown_key_is_named_as_written() -> None:
    """`lam` is not a key of [control] (the key is `lambda`): the message names `lam`."""
    assert _error(small(control="lam = 1.0")) == "x.toml: control.lam: unknown key"
    assert _error(small(control="lamb = 1.0")) == "x.toml: control.lamb: unknown key"
    assert _error(small(sub=("lambda = 1.0", 'lambda = "1"'))) == "x.toml: control.lambda: Expected `float`, got `str`"


def test_text_without_a_source_is_named_by_the_default() -> None:
    with pytest.raises(ScenarioError) as info:
        loads_scenario(small(sub=("K = 1.0", "K = 0.0")))
    assert str(info.value) == "<scenario>: control.K: must be > 0, got 0.0"
