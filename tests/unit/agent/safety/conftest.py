"""Shared fixtures of the reference planner's tests: the paper's environment and synthetic worlds."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest

from agent.safety.environment import Environment
from agent.safety.havens import HavenMap, build_haven_map
from agent.safety.plan import PlanParams
from wire.scenario import Constraint, Obstacle, Scenario, load_scenario
from wire.overrides import with_overrides

PAPER = "scenarios/paper.toml"
MARGIN = 0.5


@pytest.fixture(scope="session")
def paper_scenario() -> Scenario:
    return with_overrides(load_scenario(PAPER), filter="ob-cbf")


@pytest.fixture(scope="session")
def paper_env(paper_scenario: Scenario) -> Environment:
    return Environment.from_scenario(paper_scenario)


@pytest.fixture(scope="session")
def paper_havens(paper_env: Environment) -> HavenMap:
    return build_haven_map(paper_env, margin=MARGIN, cell=0.5)


@pytest.fixture(scope="session")
def params() -> PlanParams:
    return PlanParams(step_ticks=5, horizon=20, replan_ticks=5, v_max=1.0, a_max=2.0, margin=MARGIN)


def world(paper_scenario: Scenario, obstacles: list[tuple[list[str], float]],
          constraints: list[tuple[list[float], float]] = (), duration_s: float = 60.0) -> Scenario:
    """The paper's scenario with other discs and half-planes (a synthetic world for one test)."""
    obs = [Obstacle(id=i + 1, position=p, radius=r) for i, (p, r) in enumerate(obstacles)]
    cons = [Constraint(a=list(a), b=b) for a, b in constraints]
    run = msgspec.structs.replace(paper_scenario.run, duration_s=duration_s)
    return msgspec.structs.replace(paper_scenario, obstacle=obs, constraint=cons, run=run)


def clearance_margin(env: Environment, pts: np.ndarray, ts: np.ndarray) -> float:
    """Smallest exact clearance of points at times (brute force, exact path evaluation)."""
    c = env.clearance(pts, ts)
    return float(c.min()) if c.size else np.inf
