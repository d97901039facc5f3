"""The types a follower's law and its safety layer both read: its gains, what it knows before the
run (:class:`FollowerSpec`), and the neighbour and obstacle states it receives.

Below both :mod:`agent.law` and :mod:`agent.safety`, so neither imports the other for a type.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from plant.barriers import Geometry
from plant.models import ELModel

__all__ = ["Gains", "FollowerSpec", "NeighborState", "ObstacleState"]


@dataclass(frozen=True)
class Gains:
    sigma: float
    lam: float
    K: float
    Xi: float
    tau_max: float


@dataclass(frozen=True)
class FollowerSpec:
    """Everything a follower knows before the run starts (no true parameters)."""

    agent_id: int
    model: ELModel
    theta0: np.ndarray  # nominal parameters: initial estimate and the model of the CBFs
    theta_bounds: np.ndarray  # (p, 2) known box for the projection of (12) and R-CBF
    neighbors: tuple[int, ...]  # in-neighbour ids (followers and leaders)
    leader_ids: frozenset[int]
    gains: Gains
    # the filter variant's parameter struct (one of agent.safety.filters.FilterParams); typed here as
    # object so that this module stays below the safety layer that reads it
    safety: object
    geometry: Geometry
    dt: float
    v0: np.ndarray = field(default_factory=lambda: np.zeros(2))


@dataclass(frozen=True)
class NeighborState:
    """A state message: follower (q, dq, v_hat) or leader (q, dq, v=dq), sent at tick ``seq``."""

    sender: int
    seq: int
    q: np.ndarray
    dq: np.ndarray
    v: np.ndarray


@dataclass(frozen=True)
class ObstacleState:
    p: np.ndarray  # (no, d)
    v: np.ndarray
    a: np.ndarray
