"""The committed-plan recursion: a reference that always follows a verified plan ending in a haven.

:class:`CommittedPlanner` holds the committed :class:`~agent.safety.plan.Plan` of one follower.
Every ``replan_ticks`` control ticks it builds a candidate from the committed plan's state at
that tick (goals from :class:`~agent.safety.goal.GoalPlanner`, terminal cell chosen before the
solve) and commits it only if the QP solved **and** :func:`~agent.safety.plan.verify` passes;
otherwise the committed plan runs on.  The committed plan's tail rests in a haven, so it stays
valid forever, and by induction the reference is always on a verified plan.

Candidates per replan, in order (the first that solves and verifies is committed):

1. terminal cell: the haven nearest to the point the route reaches within the horizon;
2. terminal cell: the committed plan's own terminal cell.  When ``replan_ticks`` is a multiple
   of ``step_ticks`` the committed plan, shifted, is a feasible point of this problem (its knots
   are knots of the new grid, it meets its own tangent rows with equality and rests in that
   cell), so the QP is feasible up to the solver's tolerance.

The first plan (:meth:`CommittedPlanner.initial_plan`) is "rest at q0" when q0 is a haven from
t0 on, else a plan from rest at q0 to the nearest haven; a follower without one is not
certified from its start.

Everything is a pure function of the arguments: no clock, no randomness, fixed solver settings.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .environment import Environment
from .goal import GoalPlanner
from .havens import HavenMap
from .plan import OCT, Plan, PlanParams, PlanQP, rest_plan, verify

__all__ = ["CommittedPlanner"]

#: the longer horizon a first plan may take, in plan horizons
LONG_START = 4

#: the terminal cell's box is shrunk by this (solver tolerance) so the terminal point is inside it
_CELL_SHRINK = 1e-6


class CommittedPlanner:
    """One follower's committed reference plan and its commit rule (module docstring).

    Parameters
    ----------
    env : Environment
        The scenario's discs and half-planes (shared, read-only).
    havens : HavenMap
        The haven map built for ``params.margin`` (or a larger margin).
    params : PlanParams
        Plan shape, bounds and margin.
    haven_radius : float
        Search radius of the terminal cell around the route's point.
    """

    def __init__(self, env: Environment, havens: HavenMap, params: PlanParams, haven_radius: float = 3.0) -> None:
        if havens.margin < params.margin:
            raise ValueError("the haven map's margin is smaller than the plan's")
        self.env = env
        self.havens = havens
        self.params = params
        self.h = params.step_ticks * env.period_s
        self.qp = PlanQP(env, params)
        self.goal = GoalPlanner(env, params.margin, params.v_max, self.h, params.horizon)
        self.haven_radius = float(haven_radius)
        self.plan: Plan | None = None
        self.certified = False
        #: why the start is not certified ("" when it is)
        self.reason = "no initial plan"
        self.commits = 0
        #: candidates that solved but failed verify (never executed)
        self.rejections = 0
        #: QP solves that did not return SOLVED
        self.failures = 0
        self.last_replan_tick = -1

    # -- the start -----------------------------------------------------------------------
    def initial_plan(self, q0: np.ndarray, t0: float = 0.0) -> tuple[bool, str]:
        """Commit the first plan for a follower at rest at ``q0`` at ``t0`` (a control tick).

        Returns
        -------
        ok, reason : bool, str
            Whether a verified first plan exists (the follower is certified from its start).
        """
        p = self.params
        q0 = np.asarray(q0, dtype=float)
        rest = rest_plan(t0, self.h, q0, p.horizon)
        ok, _, reason = verify(rest, self.env, self.havens, p)
        if ok:
            self._commit(rest)
        else:
            # the plan's own horizon first, then a longer one (a start that a mover sweeps later in the
            # run needs a haven farther away than one horizon reaches); the replans later are short again
            for horizon in (p.horizon, LONG_START * p.horizon):
                pl = dataclasses.replace(p, horizon=horizon)
                ok, reason, plan = self._plan_to_haven(q0, t0, pl)
                if ok and plan is not None:
                    self._commit(plan)
                    break
        if not ok:
            # not certified: the follower rests at q0 (the lead's check refuses the run)
            self.plan = rest
        self.certified = ok
        self.reason = "" if ok else reason
        self.last_replan_tick = int(round(t0 / self.env.period_s))
        return ok, self.reason

    def _plan_to_haven(self, q0: np.ndarray, t0: float, pl: PlanParams) -> tuple[bool, str, Plan | None]:
        """A verified plan from rest at ``q0`` to the nearest haven it can reach and stop in."""
        span = pl.horizon * self.h
        # half the horizon accelerating, half braking
        reach = 0.9 * min(OCT * pl.v_max * span, 0.25 * OCT * pl.a_max * span * span)
        cell = self.havens.nearest_haven(q0, t0 + span, radius=reach)
        if cell is None:
            return False, "no haven within reach", None
        qp = self.qp if pl.horizon == self.params.horizon else PlanQP(self.env, pl)
        lo, hi = self.havens.cell_box(*cell, shrink=_CELL_SHRINK)
        goals = np.tile(self.havens.centre(*cell), (pl.horizon, 1))
        sol = qp.solve(q0, np.zeros(2), t0, goals, np.tile(q0, (pl.horizon, 1)), lo, hi)
        if sol.plan is None:
            return False, f"qp {sol.status}", None
        ok, _, reason = verify(sol.plan, self.env, self.havens, pl)
        return ok, reason, sol.plan

    # -- every tick ----------------------------------------------------------------------
    def step(self, t: float, target: np.ndarray, target_velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The reference ``(r, r', r'')`` at control tick ``t``; replans every ``replan_ticks``.

        Parameters
        ----------
        t : float
            Time of this control tick (``k * T``).
        target, target_velocity : ndarray (2,)
            The follower's target and its velocity at ``t``.
        """
        if self.plan is None:
            raise RuntimeError("initial_plan() first")
        tick = int(round(t / self.env.period_s))
        if tick > self.last_replan_tick and tick % self.params.replan_ticks == 0:
            self.last_replan_tick = tick
            self.replan(t, target, target_velocity)
        return self.plan.sample(t)

    def replan(self, t: float, target: np.ndarray, target_velocity: np.ndarray) -> bool:
        """Try the candidates of the module docstring at ``t``; True when one was committed."""
        assert self.plan is not None
        p, h, N = self.params, self.h, self.params.horizon
        r, v, _ = self.plan.sample(t)
        knot_ts = t + h * np.arange(1, N + 1)
        prev, _ = self.plan.sample_many(knot_ts)
        goals = self.goal.goals(r, t, np.asarray(target, dtype=float), np.asarray(target_velocity, dtype=float))
        t_end = t + N * h
        cells = []
        reach = self._reach(v)
        c1 = self.havens.nearest_haven(self.goal.along(reach), t_end, radius=self.haven_radius)
        if c1 is not None:
            cells.append(c1)
        old = self.havens.cell_of(self.plan.knots()[0][-1])
        if old is not None and old not in cells:
            cells.append(old)
        for cell in cells:
            lo, hi = self.havens.cell_box(*cell, shrink=_CELL_SHRINK)
            sol = self.qp.solve(r, v, t, goals, prev, lo, hi)
            if sol.plan is None:
                self.failures += 1
                continue
            ok, _, _ = verify(sol.plan, self.env, self.havens, p)
            if ok:
                self._commit(sol.plan)
                return True
            self.rejections += 1
        return False

    def _reach(self, v: np.ndarray) -> float:
        """A distance the reference can cover within the horizon and still stop (heuristic, shrunk)."""
        p = self.params
        span = p.horizon * self.h
        a_e = 0.7 * OCT * p.a_max
        v_e = OCT * p.v_max
        cruise = v_e * max(span - v_e / a_e, 0.0)
        speed = float(np.linalg.norm(v))
        return 0.9 * max(cruise, speed * speed / (2.0 * a_e))

    def _commit(self, plan: Plan) -> None:
        self.plan = plan
        self.commits += 1

    # -- digests -------------------------------------------------------------------------
    def state(self) -> np.ndarray:
        """Flat float array for digests: the committed plan, then commits, rejections, failures, certified."""
        plan = self.plan.state() if self.plan is not None else np.full(6 + 2 * self.params.horizon, math.nan)
        return np.concatenate([plan, [float(self.commits), float(self.rejections), float(self.failures),
                                      float(self.certified)]])
