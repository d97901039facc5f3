"""The follower's controller for its spec: the ``reference`` law or the paper's law with a filter."""

from __future__ import annotations

from agent.law.controller import FollowerController
from agent.law.reference_controller import ReferenceController, ReferenceParams
from agent.spec import FollowerSpec

__all__ = ["make_controller"]


def make_controller(spec: FollowerSpec) -> FollowerController:
    """:class:`ReferenceController` when the spec's safety parameters are the reference filter's,
    else :class:`FollowerController` with the filter variant the spec names."""
    if isinstance(spec.safety, ReferenceParams):
        return ReferenceController(spec)
    return FollowerController(spec)
