"""Follower-follower rows on the neighbours' delayed samples, robust to the delay.

Opt-in with ``[safety] agent_radius = r``: every two followers keep centre distance
>= 2 r.  Follower i knows neighbour j only through j's last sample, sent ``age``
seconds ago: position ``q_j``, velocity ``dq_j``.  With every follower's speed at
most ``v_max`` (``[safety] speed_max``; 4 x the leaders' largest speed unless set),
j's position now and until the next sample satisfies

    |p_j(t) - (q_j + dq_j age)| <= 2 v_max (age + T)

(the velocity can turn by at most 2 v_max between the sample and now), so i keeps
the disc of radius ``2 r + 2 v_max (age + T)`` around the prediction, and takes the
whole responsibility (no half share: the neighbour may not hear i, and their data
are not consistent under delay).  The disc moves toward i at the worst-case speed
``v_max`` along the line of centres (the row's velocity term).  The neighbour's
acceleration is not known; the rows use 0 for it (docs/safety.md, "Pairs").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["PairStates", "neighbour_discs", "pair_distances"]


@dataclass(frozen=True)
class PairStates:
    """The follower neighbours' last samples: q, dq (m, d), age_s (m,), known (m,) bool.

    ``age_s`` is the sample's age at the *next* control tick (the row must hold until then).
    """

    q: np.ndarray
    dq: np.ndarray
    age_s: np.ndarray
    known: np.ndarray


def neighbour_discs(q: np.ndarray, pairs: PairStates | None, v_max: float, m: int, d: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """(centres, velocities) of m discs of radius 2 r for the rows, inflated by the delay.

    The inflation 2 v_max (age + T) is put into the centre (moved away from q by it),
    so that ``|q - centre| - 2 r`` is the clearance to the inflated disc.  A neighbour
    never heard from is placed out of reach (its row cannot bind).
    """
    centres = np.full((m, d), 1e9)
    vel = np.zeros((m, d))
    if pairs is None:
        return centres, vel
    for j in range(m):
        if not pairs.known[j]:
            continue
        age = float(pairs.age_s[j])
        pred = pairs.q[j] + pairs.dq[j] * age
        diff = q - pred
        dist = math.sqrt(float(diff @ diff))
        n = diff / dist if dist > 1e-12 else np.eye(d)[0]
        inflate = 2.0 * v_max * age
        centres[j] = pred - inflate * n
        vel[j] = v_max * n  # toward q at the worst-case speed
    return centres, vel


def pair_distances(q: np.ndarray) -> np.ndarray:
    """Centre distances of every pair of followers at one instant, q (m, d) -> (m (m - 1) / 2,)."""
    i, j = np.triu_indices(q.shape[0], 1)
    return np.linalg.norm(q[i] - q[j], axis=1)
