"""The controller over a sequence of ticks, against a bookkeeping model written out here.

``test_control_law.py`` checks one step of (6)-(12) with every neighbour heard at the same
tick.  Here the messages arrive as a network delivers them: some neighbours not yet heard,
out of order (an older sample after a newer one is ignored), repeated, from senders that are
no in-neighbour, ticks skipped, and samples older than the controller's history (stale:
dropped and counted).  The model below keeps the follower's own state of every tick it was
stepped at and the newest sample of every in-neighbour in dictionaries, and computes (6)-(12)
from them; the controller's filter is replaced by a recorder that returns a torque of its own,
so the plumbing of the filter's inputs and outputs (``tau_prev`` is the last *filtered*
torque) is checked too.
"""

from __future__ import annotations

import functools
from dataclasses import replace
from pathlib import Path

import msgspec
import numpy as np
import pytest

from agent.law.controller import HISTORY, FollowerController
from agent.safety.filter_base import FilterOutput
from agent.setup import follower_specs
from agent.spec import NeighborState, ObstacleState
from wire.scenario import load_scenario
from wire.overrides import with_overrides

PAPER = Path(__file__).resolve().parents[4] / "scenarios" / "paper.toml"


def dynamics(model, q, dq, x, y, theta) -> np.ndarray:  # noqa: ANN001
    return model.M(q, theta) @ x + model.C(q, dq, theta) @ y + model.G(q, theta)


def regressor_by_columns(model, q, dq, x, y) -> np.ndarray:  # noqa: ANN001
    return np.column_stack([dynamics(model, q, dq, x, y, e) for e in np.eye(model.nparam)])


class Recorder:
    """A filter that records its inputs and answers with a torque drawn here (not tau_bar)."""

    name, qp = "recorder", None

    def __init__(self, rng: np.random.Generator, d: int) -> None:
        self.rng, self.d, self.calls = rng, d, []

    def apply(self, t, q, dq, tau_bar, ob, tau_prev) -> FilterOutput:  # noqa: ANN001
        out = FilterOutput(self.rng.normal(size=self.d), f"mode{len(self.calls)}", int(self.rng.integers(1, 10**6)),
                           self.rng.normal(size=3))
        self.calls.append({"t": t, "q": q.copy(), "dq": dq.copy(), "tau_bar": tau_bar.copy(), "ob": ob,
                           "tau_prev": np.array(tau_prev, copy=True), "out": out})
        return out

    def state(self) -> list[np.ndarray]:
        return [np.array([7.0, 8.0])]


@functools.cache
def paper_spec():  # noqa: ANN201
    sc = with_overrides(load_scenario(PAPER), filter="ob-cbf")
    sc = msgspec.structs.replace(sc, safety=msgspec.structs.replace(sc.safety, filter="none"))
    return follower_specs(sc, only=0)[0]


class GeneralModel:
    """A model of the project without its float products ``regress2``: the controller then runs
    its general law (any d, any parameter count) instead of the d = 2 float path; both must be
    the bookkeeping below."""

    def __init__(self, model) -> None:  # noqa: ANN001
        self._model = model

    def __getattr__(self, name: str):  # noqa: ANN204
        if name == "regress2":
            raise AttributeError(name)
        return getattr(self._model, name)


#: each test runs on both implementations of the law: the d = 2 float path and the general one
LAW = pytest.mark.parametrize("general", [False, True], ids=["float-path", "general-law"])


def spec_with(v0: np.ndarray, general: bool = False):  # noqa: ANN201
    spec = paper_spec()
    if general:
        spec = replace(spec, model=GeneralModel(spec.model))
    # a box wide enough that (12) moves freely, narrow in one parameter so the projection acts
    return replace(spec, v0=v0, geometry=replace(spec.geometry, radii=np.zeros(0), con_a=np.zeros((0, 2)),
                                                 con_b=np.zeros(0)), theta_bounds=np.array([[-5.0, 5.0], [-5.0, 5.0], [0.54, 0.56]]),
                   gains=replace(spec.gains, Xi=3.0))


class Model:
    """The bookkeeping of (6)-(12) with dictionaries: own state per tick, newest sample per neighbour."""

    def __init__(self, spec) -> None:  # noqa: ANN001
        self.spec = spec
        self.v_hat = np.array(spec.v0, dtype=float)
        self.theta = np.array(spec.theta0, dtype=float)
        self.own: dict[int, np.ndarray] = {}
        self.newest: dict[int, NeighborState] = {}
        self.k_prev: int | None = None

    def period(self, k: int) -> float:
        """(6) and (12) integrate over the time since the last step (ticks skipped in real time), capped
        where forward Euler of (6) keeps a factor 2 of stability: lam * in-degree * h <= 1/2."""
        dt, g = self.spec.dt, self.spec.gains
        gap = 1 if self.k_prev is None else k - self.k_prev
        self.k_prev = k
        return dt if gap <= 1 else min(gap * dt, max(dt, 0.5 / (g.lam * len(self.spec.neighbors))))

    def step(self, k: int, q: np.ndarray, dq: np.ndarray, inbox: list[NeighborState]) -> tuple:
        spec, g, d = self.spec, self.spec.gains, self.spec.model.dof
        self.own[k] = np.concatenate([q, dq, self.v_hat])
        for m in inbox:
            if m.sender in spec.neighbors and (m.sender not in self.newest or m.seq > self.newest[m.sender].seq):
                self.newest[m.sender] = m
        fresh = [m for m in self.newest.values() if k - m.seq < HISTORY]
        stale = len(self.newest) - len(fresh)
        sums = sum((self.own[m.seq] - np.concatenate([m.q, m.dq, m.v]) for m in fresh), np.zeros(3 * d))
        pos, vel, obs = sums[:d], sums[d:2 * d], sums[2 * d:]
        vdot = -g.lam * obs  # (6)
        zeta_d = self.v_hat - g.sigma * pos  # (7)
        zeta_dd = vdot - g.sigma * vel  # (10)
        vartheta = dq - zeta_d  # (8)
        model = spec.model
        tau_bar = -g.K * vartheta + dynamics(model, q, dq, zeta_dd, zeta_d, self.theta)  # (11)
        Y = regressor_by_columns(model, q, dq, zeta_dd, zeta_d)
        lo, hi = spec.theta_bounds[:, 0], spec.theta_bounds[:, 1]
        h = self.period(k)
        self.theta = np.clip(self.theta - h * g.Xi * Y.T @ vartheta, lo, hi)  # (12) on the box
        self.v_hat = self.v_hat + h * vdot
        return tau_bar, stale


@LAW
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_delivered_sequence_is_the_bookkeeping_of_6_to_12(seed: int, general: bool) -> None:
    rng = np.random.default_rng(seed)
    spec = spec_with(rng.normal(size=2), general)
    ctrl = FollowerController(spec)
    rec = ctrl.filter = Recorder(rng, 2)
    ref = Model(spec)
    assert (ctrl._law2 is None) == general  # the parametrization does pick the implementation
    ob = ObstacleState(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2)))
    # ticks with gaps, one of them longer than the history (every sample before it goes stale)
    ticks = [0, 1, 2, 5, 6, 7, 9, 12, 13, 14, 15, 16, 20]
    ticks += [ticks[-1] + HISTORY + 3, ticks[-1] + HISTORY + 4, ticks[-1] + HISTORY + 6, ticks[-1] + HISTORY + 7]
    ticks += [ticks[-1] + HISTORY - 2, ticks[-1] + HISTORY - 1, ticks[-1] + HISTORY]
    stepped: list[int] = []
    stales, prev_tau = [], np.zeros(2)
    for i, k in enumerate(ticks):
        inbox = []
        if i >= 2:  # from the third tick on: messages from ticks already stepped, any order
            for _ in range(int(rng.integers(0, 5))):
                sender = int(rng.choice([*spec.neighbors, 99]))  # 99: not an in-neighbour
                if i < 5 and sender == spec.neighbors[0]:
                    continue  # the first neighbour stays unheard for a while
                seq = int(rng.choice(stepped))
                nv = rng.normal(size=2)
                inbox.append(NeighborState(sender, seq, rng.normal(size=2), rng.normal(size=2), nv))
        q, dq = rng.normal(size=2), rng.normal(size=2)
        out = ctrl.step(k, q, dq, inbox, ob)
        tau_bar, stale = ref.step(k, q, dq, inbox)
        call = rec.calls[-1]
        np.testing.assert_allclose(out.tau_bar, tau_bar, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(call["tau_bar"], tau_bar, rtol=1e-10, atol=1e-10)
        assert out.stale == stale
        stales.append(stale)
        np.testing.assert_allclose(ctrl.theta_hat, ref.theta, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(ctrl.v_hat, ref.v_hat, rtol=1e-10, atol=1e-12)
        # the filter saw this tick's time and state and the last filtered torque; its output is the step's
        assert call["t"] == pytest.approx(k * spec.dt) and call["ob"] is ob
        np.testing.assert_array_equal(call["q"], q)
        np.testing.assert_array_equal(call["dq"], dq)
        np.testing.assert_array_equal(call["tau_prev"], prev_tau)
        fo = call["out"]
        assert out.tau is fo.tau and out.s is fo.s and out.mode == fo.mode and out.qp_ns == fo.qp_ns
        prev_tau = fo.tau
        stepped.append(k)
        # state_vector: v_hat, theta_hat, then the filter's state
        np.testing.assert_allclose(ctrl.state_vector(), np.concatenate([ref.v_hat, ref.theta, [7.0, 8.0]]), rtol=1e-10, atol=1e-12)
    assert max(stales) > 0  # the long gap did make samples stale (the check is not vacuous)
    assert len(ref.newest) == len(spec.neighbors)


@LAW
def test_rejoin_pairs_old_samples_with_the_rejoined_state_and_restarts_the_observer(general: bool) -> None:
    rng = np.random.default_rng(5)
    spec = spec_with(np.array([0.3, -0.2]), general)
    ctrl = FollowerController(spec)
    rec = ctrl.filter = Recorder(rng, 2)
    ob = ObstacleState(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2)))
    for k in range(3):
        ctrl.step(k, rng.normal(size=2), rng.normal(size=2), [], ob)
    theta_before = ctrl.theta_hat.copy()
    q, dq = rng.normal(size=2), rng.normal(size=2)
    ctrl.rejoin(q, dq)
    np.testing.assert_array_equal(ctrl.v_hat, dq)
    np.testing.assert_array_equal(ctrl.theta_hat, theta_before)  # the estimate is not reset by rejoin
    # a sample sent at tick 1 (before the rejoin) is paired with the rejoined state (q, dq, v_hat = dq)
    k = 10
    msgs = [NeighborState(n, 1, rng.normal(size=2), rng.normal(size=2), rng.normal(size=2)) for n in spec.neighbors]
    q1, dq1 = rng.normal(size=2), rng.normal(size=2)
    out = ctrl.step(k, q1, dq1, msgs, ob)
    np.testing.assert_array_equal(rec.calls[-1]["tau_prev"], np.zeros(2))  # no torque before the rejoin
    g, model = spec.gains, spec.model
    pos = sum(q - m.q for m in msgs)
    vel = sum(dq - m.dq for m in msgs)
    obs = sum(dq - m.v for m in msgs)
    vdot = -g.lam * obs
    zeta_d = dq - g.sigma * pos
    zeta_dd = vdot - g.sigma * vel
    tau_bar = -g.K * (dq1 - zeta_d) + dynamics(model, q1, dq1, zeta_dd, zeta_d, theta_before)
    np.testing.assert_allclose(out.tau_bar, tau_bar, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(ctrl.v_hat, dq + spec.dt * vdot, rtol=1e-12, atol=1e-14)


@LAW
def test_the_controller_starts_from_its_spec(general: bool) -> None:
    spec = spec_with(np.array([0.25, -0.75]), general)
    ctrl = FollowerController(spec)
    np.testing.assert_array_equal(ctrl.v_hat, [0.25, -0.75])
    np.testing.assert_array_equal(ctrl.theta_hat, spec.theta0)
    assert ctrl.qp is None  # the unfiltered variant has no QP
    # the estimate is a copy: stepping the controller leaves the spec's nominal parameters alone
    theta0 = np.array(spec.theta0, copy=True)
    ob = ObstacleState(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2)))
    ctrl.step(0, np.ones(2), np.ones(2), [], ob)
    ctrl.step(1, np.ones(2), -np.ones(2), [NeighborState(spec.neighbors[0], 0, np.zeros(2), np.zeros(2), np.zeros(2))], ob)
    assert not np.array_equal(ctrl.theta_hat, theta0)
    np.testing.assert_array_equal(spec.theta0, theta0)
    np.testing.assert_array_equal(spec.v0, [0.25, -0.75])


@pytest.mark.parametrize(("last", "k"), [(5, 9), (HISTORY + 7, HISTORY + 12), (3, 3 + HISTORY + 10)])
def test_hold_history_writes_only_the_skipped_ticks(last: int, k: int) -> None:
    """Ticks strictly between ``last`` and ``k`` get the state of ``last``; every other row of
    the history (ticks before ``last``, ``last`` itself, ``k``) is left alone.  With more ticks
    skipped than the history holds, the whole history is that state."""
    spec = spec_with(np.zeros(2))
    ctrl = FollowerController(spec)
    rows = ctrl.hist.shape[0]
    ctrl.hist[:] = np.arange(ctrl.hist.size, dtype=float).reshape(ctrl.hist.shape)
    before = ctrl.hist.copy()
    ctrl.hold_history(last, k)
    src = before[last % rows]
    skipped = {s % rows for s in range(last + 1, k)}
    expect = before.copy()
    expect[sorted(skipped)] = src
    np.testing.assert_array_equal(ctrl.hist, expect)


@LAW
@pytest.mark.parametrize("unheard", [False, True])
def test_a_sample_from_tick_0_is_used_until_its_own_state_leaves_the_history(unheard: bool, general: bool) -> None:
    """The own history holds the last HISTORY ticks (k - HISTORY + 1 .. k): a sample sent at tick 0
    is paired with the own state of tick 0 up to tick HISTORY - 1, and is stale at tick HISTORY
    (its own state is gone).  With every in-neighbour heard and with one never heard."""
    rng = np.random.default_rng(11)
    spec = spec_with(rng.normal(size=2), general)
    ctrl = FollowerController(spec)
    ctrl.filter = Recorder(rng, 2)
    ref = Model(spec)
    ob = ObstacleState(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2)))
    senders = spec.neighbors[1:] if unheard else spec.neighbors
    stale = []
    for i, k in enumerate([0, 1, HISTORY - 1, HISTORY, HISTORY + 1]):
        inbox = [NeighborState(n, 0, rng.normal(size=2), rng.normal(size=2), rng.normal(size=2))
                 for n in senders] if i == 1 else []
        q, dq = rng.normal(size=2), rng.normal(size=2)
        out = ctrl.step(k, q, dq, inbox, ob)
        tau_bar, n_stale = ref.step(k, q, dq, inbox)
        np.testing.assert_allclose(out.tau_bar, tau_bar, rtol=1e-10, atol=1e-10)
        assert out.stale == n_stale
        stale.append(n_stale)
    assert stale == [0, 0, 0, len(senders), len(senders)]


@LAW
def test_a_message_stamped_after_the_tick_being_stepped_waits_for_its_tick(general: bool) -> None:
    """A real-time follower behind its neighbours is handed samples of ticks it has not stepped: each is
    used from the first step at or after its own tick, exactly as if it had been delivered then (its
    own state of that tick does not exist before; the history row of that index is another tick's)."""
    rng = np.random.default_rng(5)
    spec = spec_with(rng.normal(size=2), general)
    early, on_time = FollowerController(spec), FollowerController(spec)
    early.filter, on_time.filter = Recorder(np.random.default_rng(1), 2), Recorder(np.random.default_rng(1), 2)
    ob = ObstacleState(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2)))
    nb = spec.neighbors
    late_for: dict[int, list[NeighborState]] = {}
    held_back: list[int] = []
    ticks = [*range(0, 12), 15, 16, 20, 21, 22]  # with skipped ticks, as a real-time follower has
    for k in ticks:
        inbox_early = []
        for j, sender in enumerate(nb):
            # one sample per neighbour from tick k - 1 (on time) and one from tick k + 2 + j (ahead)
            for seq in (k - 1, k + 2 + j):
                if seq < 0:
                    continue
                m = NeighborState(sender, seq, rng.normal(size=2) * 30.0, rng.normal(size=2), rng.normal(size=2))
                inbox_early.append(m)
                late_for.setdefault(max(seq, k), []).append(m)
        # the on-time controller gets each sample at its own tick (or the next one it steps)
        due = [m for t in sorted(late_for) if t <= k for m in late_for.pop(t)]
        q, dq = rng.normal(size=2), rng.normal(size=2)
        a = early.step(k, q, dq, inbox_early, ob)
        b = on_time.step(k, q, dq, due, ob)
        np.testing.assert_array_equal(a.tau_bar, b.tau_bar)
        np.testing.assert_array_equal(early.v_hat, on_time.v_hat)
        held_back.append(len(early._ahead))
    assert min(held_back) > 0  # the test does hand it samples ahead of its tick, at every step
