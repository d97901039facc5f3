"""Run metrics: containment error (17) and its lower bound, every s_k per follower, pair distances, QP activity, timing.

A pure accumulator fed once per tick; :meth:`Metrics.summary` returns the
``summary.json`` dictionary.  The same accumulator serves the in-process run
and the multi-process launcher (which feeds it the world's and the agents'
reports).
"""

from __future__ import annotations

import hashlib
from collections import Counter

import numpy as np

from runtime.histogram import TimingSamples

__all__ = ["Metrics", "digest_of", "percentiles"]

#: a follower counts as "free" when no barrier row of its filter was active for this long
FREE_AFTER_S = 10.0
#: and the initial transient is over
TRANSIENT_S = 60.0


def percentiles(values_ns: list[int] | np.ndarray | TimingSamples) -> dict[str, float]:
    """p50/p99/min/max of nanosecond samples, in microseconds (a folded :class:`TimingSamples`: within 0.5 %)."""
    if isinstance(values_ns, TimingSamples):
        if not len(values_ns):
            return {"p50": 0.0, "p99": 0.0, "min": 0.0, "max": 0.0, "n": 0}
        p50, p99 = values_ns.quantiles([0.5, 0.99]) / 1e3
        lo, hi = values_ns.min_max()
        return {"p50": float(p50), "p99": float(p99), "min": lo / 1e3, "max": hi / 1e3, "n": len(values_ns)}
    a = np.asarray(values_ns, dtype=float) / 1e3
    if a.size == 0:
        return {"p50": 0.0, "p99": 0.0, "min": 0.0, "max": 0.0, "n": 0}
    return {
        "p50": float(np.percentile(a, 50)),
        "p99": float(np.percentile(a, 99)),
        "min": float(a.min()),
        "max": float(a.max()),
        "n": int(a.size),
    }


def digest_of(*arrays: np.ndarray) -> str:
    """sha256 of the exact float64 bytes of the given arrays (determinism checks)."""
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()[:32]


class Metrics:
    """Accumulates per-tick observations of the swarm."""

    def __init__(self, follower_ids: list[int], barrier_names: list[str], dt: float,
                 pair_distance: float = 0.0) -> None:
        self.ids = follower_ids
        self.names = barrier_names
        self.dt = dt
        m, nb = len(follower_ids), len(barrier_names)
        self.min_s = np.full((m, nb), np.inf)
        self.min_s_t = np.zeros((m, nb))
        self.ever_violated = np.zeros((m, nb), dtype=bool)
        self.err_sum = 0.0
        self.err_max = 0.0
        self.err_final = 0.0
        # a long soak appends one sample per follower and tick: the free-error sum and count, and
        # timing samples of bounded size (runtime.histogram), never a growing list
        self.err_free_sum = 0.0
        self.err_free_max = -np.inf
        self.err_free_n = 0
        self.last_active = np.full(m, -np.inf)
        self.modes: Counter[str] = Counter()
        self.active_steps = 0
        self.filter_steps = 0
        self.tau_max = 0.0
        self.step_ns = TimingSamples()
        self.qp_ns = TimingSamples()
        self.stale = 0
        self.ticks = 0
        self.min_pair_distance = np.inf
        self._pairs = np.triu_indices(m, k=1)
        #: followers closer than this (centre distance) collide; 0: no pair check
        self.pair_distance = pair_distance
        self.pair_violated = np.zeros(self._pairs[0].size, dtype=bool)
        # the containment error's lower bound for any safe controller (plant.free_set), sampled
        self.bound_n = 0
        self.bound_sum = 0.0
        self.bound_max = 0.0
        self.excess_sum = 0.0
        self.bound_empty = 0  # samples at which the free set was empty (no bound)

    def observe(self, t: float, s: np.ndarray, err: np.ndarray, modes: list[str], tau: np.ndarray,
                q: np.ndarray | None = None) -> None:
        """One tick: s (m, nb) true safety values, err (m,) containment errors, filter modes, torques,
        and the followers' positions q (m, d) for the smallest distance between two of them."""
        self.ticks += 1
        if q is not None and self._pairs[0].size:
            gaps = q[self._pairs[0]] - q[self._pairs[1]]
            dist = np.sqrt(np.einsum("ij,ij->i", gaps, gaps))
            self.min_pair_distance = min(self.min_pair_distance, float(dist.min()))
            if self.pair_distance > 0:
                self.pair_violated |= dist < self.pair_distance
        below = s < self.min_s
        self.min_s = np.where(below, s, self.min_s)
        self.min_s_t = np.where(below, t, self.min_s_t)
        self.ever_violated |= s <= 0.0
        worst = float(err.max())
        self.err_sum += worst
        self.err_max = max(self.err_max, worst)
        self.err_final = worst
        for i, mode in enumerate(modes):
            self.modes[mode] += 1
            if mode in ("qp", "slack", "brake"):
                self.last_active[i] = t
        self.filter_steps += len(modes)
        self.active_steps += sum(1 for mode in modes if mode in ("qp", "slack", "brake"))
        if t > TRANSIENT_S and np.all(t - self.last_active > FREE_AFTER_S):
            self.err_free_sum += worst
            self.err_free_max = max(self.err_free_max, worst)
            self.err_free_n += 1
        self.tau_max = max(self.tau_max, float(np.abs(tau).max()))

    def observe_substeps(self, ts: np.ndarray, s: np.ndarray) -> None:
        """The true s (n, m, nb) at the plant's substep ends ``ts`` (n,): min s and violations
        over the plant's whole trajectory, not only at the control ticks."""
        j = np.argmin(s, axis=0)
        low = np.take_along_axis(s, j[None], axis=0)[0]
        below = low < self.min_s
        self.min_s = np.where(below, low, self.min_s)
        self.min_s_t = np.where(below, np.asarray(ts)[j], self.min_s_t)
        self.ever_violated |= np.any(s <= 0.0, axis=0)

    def observe_bound(self, bound: float, err: float) -> None:
        """One sample of the lower bound (the largest distance of a target to the free set) beside
        the containment error ``err`` (the largest over the followers) at the same tick."""
        if not np.isfinite(bound):
            self.bound_empty += 1
            return
        self.bound_n += 1
        self.bound_sum += bound
        self.bound_max = max(self.bound_max, bound)
        self.excess_sum += err - bound

    def summary(self) -> dict:
        per = {
            str(fid): {name: float(self.min_s[i, j]) for j, name in enumerate(self.names)}
            for i, fid in enumerate(self.ids)
        }
        return {
            "containment_error": {
                "final": self.err_final,
                "mean": self.err_sum / max(self.ticks, 1),
                "max": self.err_max,
                "free_mean": self.err_free_sum / self.err_free_n if self.err_free_n else None,
                "free_max": float(self.err_free_max) if self.err_free_n else None,
                "free_fraction": self.err_free_n / max(self.ticks, 1),
                "bound_mean": self.bound_sum / self.bound_n if self.bound_n else None,
                "bound_max": self.bound_max if self.bound_n else None,
                "excess_mean": self.excess_sum / self.bound_n if self.bound_n else None,
                "bound_samples": self.bound_n,
                "bound_empty": self.bound_empty,
            },
            "min_s": {
                "overall": float(self.min_s.min()) if self.min_s.size else None,
                "per_follower": per,
            },
            "violations": int(self.ever_violated.sum()),
            "violating_pairs": [
                f"{self.ids[i]}:{self.names[j]}" for i, j in zip(*np.nonzero(self.ever_violated))
            ],
            "qp": {
                "solves": self.filter_steps if self.names else 0,
                "solver_calls": self.modes["qp"] + self.modes["slack"] + self.modes["brake"],
                "active_frac": self.active_steps / max(self.filter_steps, 1),
                "infeasible": self.modes["slack"] + self.modes["brake"],
                "fallbacks": self.modes["brake"],
                "modes": dict(self.modes),
            },
            "tau_max": self.tau_max,
            "min_pair_distance": float(self.min_pair_distance) if np.isfinite(self.min_pair_distance) else None,
            "pair_violations": int(self.pair_violated.sum()) if self.pair_distance > 0 else None,
            "violating_follower_pairs": [f"{self.ids[i]}:{self.ids[j]}" for i, j, bad in
                                         zip(*self._pairs, self.pair_violated) if bad],
            "timing_us": {
                "control_step": percentiles(self.step_ns),
                "qp_solve": percentiles(self.qp_ns),
            },
            "stale_inputs": self.stale,
        }
