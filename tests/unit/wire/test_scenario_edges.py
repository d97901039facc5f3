"""The loader at the scenario's edge: Property 2 without ``model.param_bounds`` (the true and the
nominal models, the default box), and delay classes that are negative over all or part of the run.

The expectations are computed another way: det M and the eigenvalues of ``plant.models.Planar2.M``
on a grid of q2 (not the loader's closed form), shares of time from the closed form of a linear
schedule, and the box the filter and the check receive, read from what each is handed.
"""

from __future__ import annotations

import itertools
import logging
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_scenario import small  # the small two-follower scenario of the first part

from plant.models import Planar2
from wire.param_box import EIG_SHARE, REL_HALF_WIDTH, default_box, nominal_spread
from wire.scenario import ScenarioError, loads_scenario

ROOT = Path(__file__).resolve().parents[3]
ARM = Planar2()
Q2 = np.linspace(0.0, 2.0 * np.pi, 121)  # includes cos q2 = +-1


def _error(text: str) -> str:
    with pytest.raises(ScenarioError) as info:
        loads_scenario(text, "x.toml")
    msg = str(info.value)
    assert "\n" not in msg
    return msg


def planar(true: str, nominal: str, noise: float = 0.0, extra: str = "") -> str:
    text = small(model=f"nominal_noise = {noise!r}\n{extra}")
    text = text.replace('kind = "pointmass"', 'kind = "planar2"')
    text = text.replace("true_params = [1.0, 0.0, 0.0]", f"true_params = {true}")
    return text.replace("nominal_params = [1.0, 0.0, 0.0]", f"nominal_params = {nominal}")


def lam_min(theta: np.ndarray) -> float:
    """Smallest eigenvalue of M(q, theta) over the q2 grid, from the model's matrix."""
    return min(float(np.linalg.eigvalsh(ARM.M(np.array([0.0, q2]), theta))[0]) for q2 in Q2)


def det_min(theta: np.ndarray) -> float:
    return min(float(np.linalg.det(ARM.M(np.array([0.0, q2]), theta))) for q2 in Q2)


# -- Property 2 of the models a scenario states -----------------------------------------------------

def test_a_nominal_model_whose_inertia_is_singular_at_some_q_is_a_load_error() -> None:
    # a3 (a1 - a3) - a2^2 = 0.25 * 0.25 - 0.3^2 < 0: singular near q2 = 0, positive definite at q2 = pi/2
    theta = np.array([0.5, 0.3, 0.25])
    assert lam_min(theta) < 0 < float(np.linalg.eigvalsh(ARM.M(np.array([0.0, np.pi / 2]), theta))[0])
    msg = _error(planar("[1.0, 0.1, 0.5]", "[0.5, 0.3, 0.25]"))
    assert msg == ("x.toml: model.nominal_params: [0.5, 0.3, 0.25] reaches the corner [0.5, 0.3, 0.25], "
                   "whose inertia is not positive definite (at q2 = 0) (Property 2)")


def test_the_nominal_spread_is_checked_at_its_worst_corner() -> None:
    """nominal [1.0, 0.1, 0.5] is positive definite, but with nominal_noise 0.3 the corner
    (0.7, 0.4, 0.8) is not (a1 < a3): the error names that corner, found here by brute force."""
    worst = min(itertools.product((0.7, 1.3), (-0.2, 0.4), (0.2, 0.8)), key=lambda c: lam_min(np.array(c)))
    assert lam_min(np.array([1.0, 0.1, 0.5])) > 0 > lam_min(np.array(worst))
    msg = _error(planar("[1.0, 0.1, 0.5]", "[1.0, 0.1, 0.5]", noise=0.3))
    assert msg.startswith("x.toml: model.nominal_params: [1.0, 0.1, 0.5] +- nominal_noise 0.3 reaches the corner [")
    named = np.array([float(x) for x in msg.split("corner [")[1].split("]")[0].split(",")])
    assert lam_min(named) <= 0.0 and np.all(np.abs(named - [1.0, 0.1, 0.5]) == pytest.approx(0.3))


def test_a_plant_whose_inertia_is_not_positive_definite_is_a_load_error() -> None:
    msg = _error(planar("[0.4, 0.0, 0.5]", "[1.0, 0.1, 0.5]"))
    assert msg == ("x.toml: model.true_params: [0.4, 0.0, 0.5] has an inertia that is not positive "
                   "definite (at q2 = 0) (Property 2)")
    assert _error(small(sub=("true_params = [1.0, 0.0, 0.0]", "true_params = [-1.0, 0.0, 0.0]"))) == (
        "x.toml: model.true_params: [-1.0, 0.0, 0.0] has an inertia that is not positive definite (Property 2)")


# -- the default box -------------------------------------------------------------------------------

def test_the_default_box_holds_the_nominal_spread_and_is_well_positive_definite_at_every_corner() -> None:
    """Random planar2 nominals and noises: the box contains every follower's nominal model, every
    corner is positive definite at every q (eigenvalues of M on a grid), its smallest eigenvalue of M is at
    least EIG_SHARE of the spread's smallest eigenvalue, and it is the full +-50 % box whenever that one qualifies."""
    rng = np.random.default_rng(25)
    shrunk = full = 0
    for _ in range(30):
        c = np.array([rng.uniform(0.6, 4.0), rng.uniform(-0.3, 0.3), rng.uniform(0.1, 0.6)])
        noise = float(rng.choice([0.0, rng.uniform(0.0, 0.05)]))
        spread = nominal_spread(c, noise)
        ref = min(lam_min(np.array(k)) for k in itertools.product(*spread))
        if ref <= 1e-3:
            continue
        box = default_box("planar2", c, noise)
        assert np.all(box[:, 0] <= spread[:, 0]) and np.all(box[:, 1] >= spread[:, 1])
        eigs = [lam_min(np.array(k)) for k in itertools.product(*box)]
        assert min(eigs) > 0 and min(det_min(np.array(k)) for k in itertools.product(*box)) > 0
        assert min(eigs) >= EIG_SHARE * ref * (1 - 1e-3)
        # +-50 % of |nominal|, a zero-ish nominal measured against a tenth of the largest one
        half = REL_HALF_WIDTH * np.maximum(np.abs(c), 0.1 * np.abs(c).max())
        wide = np.stack([spread[:, 0] - half, spread[:, 1] + half], axis=1)
        if min(lam_min(np.array(k)) for k in itertools.product(*wide)) >= EIG_SHARE * ref * (1 + 1e-3):
            assert np.allclose(box, wide)
            full += 1
        else:
            assert np.all(box[:, 1] - box[:, 0] < wide[:, 1] - wide[:, 0])
            shrunk += 1
    assert full and shrunk


def test_a_point_mass_box_keeps_its_mass_positive_and_gives_zero_nominals_a_width() -> None:
    box = default_box("pointmass", [2.0, 0.0, 0.0], 0.0)
    assert box[0, 0] >= EIG_SHARE * 2.0
    assert np.all(box[1:, 0] < 0) and np.all(box[1:, 1] > 0)
    assert np.allclose(box[0], [1.0, 3.0])  # +-50 %: m >= 1, more than a quarter of 2


def test_without_param_bounds_the_check_and_the_filter_get_the_same_box(monkeypatch: pytest.MonkeyPatch) -> None:
    """A scenario without param_bounds loads; the box handed to the check's model bounds and every
    follower's projection box are one array, PD at every corner, and do not move with true_params."""
    import agent.safety.checks as checks
    from agent.setup import follower_specs
    from plant.params import nominal_parameters

    text = planar("[1.3, 0.06, 0.3]", "[1.0, 0.1, 0.5]", noise=0.1)
    sc = loads_scenario(text, "x.toml")
    assert sc.model.param_bounds is None
    seen: list[np.ndarray] = []
    real = checks.model_bounds

    def spy(model, box, nominals):  # noqa: ANN001, ANN202
        seen.append(np.array(box))
        return real(model, box, nominals)

    monkeypatch.setattr(checks, "model_bounds", spy)
    res = checks.check_scenario(sc)
    assert len(seen) == 1
    specs = follower_specs(sc)
    for spec, theta in zip(specs, nominal_parameters(sc)):
        assert np.array_equal(spec.theta_bounds, seen[0])
        assert np.all(spec.theta_bounds[:, 0] <= theta) and np.all(theta <= spec.theta_bounds[:, 1])
    assert min(lam_min(np.array(k)) for k in itertools.product(*seen[0])) > 0
    assert any("parameter box" in n for n in res.notes)
    other = loads_scenario(text.replace("true_params = [1.3, 0.06, 0.3]", "true_params = [1.1, 0.1, 0.45]"), "y.toml")
    assert np.array_equal(follower_specs(other)[0].theta_bounds, seen[0])


# -- delay classes below zero -------------------------------------------------------------------------

@pytest.mark.parametrize("delay", ["-0.3", "-0.5*abs(sin(t))", "-0.2 - 0.05*sin(t)"])
def test_a_delay_that_is_never_positive_is_a_load_error(delay: str) -> None:
    msg = _error(small(sub=('delay_s = "0.1"', f'delay_s = "{delay}"')))
    assert msg.startswith(f"x.toml: delay_class[0].delay_s: '{delay}' plus its noise (<= 0 s) is never positive")


def test_noise_that_lifts_a_negative_delay_is_a_warning_not_an_error(caplog: pytest.LogCaptureFixture) -> None:
    """-0.3 + noise in [0, 0.5]: negative where the noise is below 0.3, never surely negative."""
    with caplog.at_level(logging.WARNING, logger="wire.scenario"):
        loads_scenario(small(sub=('delay_s = "0.1"', 'delay_s = "-0.3"'), delay="noise_s = 0.5"), "x.toml")
    assert "0.0 % to 100.0 %" in caplog.text


@pytest.mark.parametrize("noise, share", [(0.0, "20.0 %"), (0.5, "10.0 % to 20.0 %")])
def test_a_delay_negative_over_part_of_the_run_warns_with_the_share_of_time(
        caplog: pytest.LogCaptureFixture, noise: float, share: str) -> None:
    """T = 0.5 t - 1 over 10 s is negative for t < 2 (20 % of the run); with noise in [0, 0.5] it is
    surely negative only for t < 1 (10 %)."""
    with caplog.at_level(logging.WARNING, logger="wire.scenario"):
        loads_scenario(small(sub=('delay_s = "0.1"', 'delay_s = "0.5*t - 1"'), delay=f"noise_s = {noise}"), "x.toml")
    lines = [r.getMessage() for r in caplog.records if r.name == "wire.scenario"]
    assert len(lines) == 1 and f"negative over {share} of the run's time" in lines[0], lines
    assert lines[0].startswith("x.toml: delay_class[0].delay_s: '0.5*t - 1'")


def test_a_delay_that_is_zero_or_positive_loads_quietly(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="wire.scenario"):
        for delay in ("0", "0.1", "0.2*abs(sin(t))"):
            loads_scenario(small(sub=('delay_s = "0.1"', f'delay_s = "{delay}"')), "x.toml")
    assert not [r for r in caplog.records if r.name == "wire.scenario"]


def test_corral_check_refuses_an_always_negative_delay_with_exit_2(tmp_path: Path) -> None:
    path = tmp_path / "neg.toml"
    path.write_text(small(sub=('delay_s = "0.1"', 'delay_s = "-0.3"')))
    proc = subprocess.run([sys.executable, "-m", "corral.cli", "check", str(path)], capture_output=True, text=True,
                          timeout=60, cwd=ROOT)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1].startswith(f"{path}: delay_class[0].delay_s: '-0.3' plus its noise")
