"""phi and gamma of the paper scenario: interval bound vs the seeded schedule of the run."""

from __future__ import annotations

from pathlib import Path

import pytest

from corral.design.delays import delay_bounds
from wire.bounds import rate_bound, value_bound
from wire.expr import Expr
from wire.scenario import load_scenario

PAPER = Path(__file__).resolve().parents[3] / "scenarios" / "paper.toml"


@pytest.fixture(scope="module")
def bounds():
    sc = load_scenario(PAPER)
    return sc, delay_bounds(sc)


def test_bounds_dominate_samples(bounds) -> None:
    sc, b = bounds
    for c in b.classes:
        assert c.phi >= c.phi_sampled - 1e-12
        assert c.gamma >= c.gamma_sampled - 1e-12
        # tight: the noise reaches within a few percent of its amplitude over 900 s
        assert c.phi - c.phi_sampled < 0.02
        assert c.gamma - c.gamma_sampled < 0.03
    assert b.phi == max(c.phi for c in b.classes)
    assert b.gamma == max(c.gamma for c in b.classes)
    assert b.gamma < 1.0


def test_agrees_with_grid_bounds(bounds) -> None:
    # netem's grid bounds add a derivative margin: they must be >= the (tighter) interval bound
    sc, b = bounds
    for dc, c in zip(sc.delay_class, b.classes):
        e = Expr(dc.delay_s)
        hi = value_bound(e, dc.noise_s, sc.run.duration_s)[1]
        assert max(0.0, hi) >= c.phi - 1e-9
        assert hi - c.phi < 0.05
        g = rate_bound(e, dc.noise_s, dc.noise_rate, sc.run.duration_s)
        assert g >= c.gamma - 1e-9 and g - c.gamma < 0.05
