"""netem.link: the seeded impairments of one link, against the definitions written out here.

``unit_hash`` is checked against SplitMix64 (Steele, Lea, Flood 2014) implemented independently
below with its published test vector; the impairments against their specification: loss drops
a fraction ``loss``, duplication adds a later copy 1-3 ticks after, reordering holds a message
1..reorder_ticks ticks, jitter adds a delay in [0, jitter_s]; all as functions of (seed, src,
dst, seq) only.
"""

from __future__ import annotations

import numpy as np
import pytest

from netem.link import Impairments, Inbox, Link, unit_hash
from netem.schedule import DelaySchedule, due_tick
from wire.expr import Expr

M64 = (1 << 64) - 1


def splitmix64_next(state: int) -> tuple[int, int]:
    """One step of the SplitMix64 generator: (new state, output)."""
    state = (state + 0x9E3779B97F4A7C15) & M64
    z = state
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & M64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & M64
    return state, z ^ (z >> 31)


def test_splitmix64_reference_vector() -> None:
    """The generator written here gives the published first outputs for seed 0 (so it is SplitMix64)."""
    state, outs = 0, []
    for _ in range(3):
        state, z = splitmix64_next(state)
        outs.append(z)
    assert outs == [0xE220A8397B1DCDAF, 0x6E789E6AA1B965F4, 0x06C45D188009454F]


def test_unit_hash_is_splitmix_chained_over_the_keys() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        keys = [int(k) for k in rng.integers(-(1 << 40), 1 << 40, size=int(rng.integers(1, 6)))]
        h = 0x1234ABCD
        for k in keys:
            h = splitmix64_next(h ^ (k & M64))[1]
        assert unit_hash(*keys) == (h >> 11) / float(1 << 53)
        assert 0.0 <= unit_hash(*keys) < 1.0


def link(imp: Impairments, seed: int = 3, delay: str = "0.1") -> Link:
    return Link(2, 5, DelaySchedule(Expr(delay), 0.0, 0.0, seed, 0), 0.02, imp, seed)


def test_no_impairment_is_the_schedules_due_tick() -> None:
    ln = link(Impairments(), delay="0.07 + 0.05*sin(t)")
    for seq in range(0, 500, 7):
        assert ln.due_ticks(seq) == [due_tick(seq, 0.07 + 0.05 * np.sin(seq * 0.02), 0.02)]
    assert ln.due_ticks(10, base_delay_s=0.5) == [due_tick(10, 0.5, 0.02)]


@pytest.mark.parametrize("p", [0.1, 0.5])
def test_loss_drops_the_fraction_it_says_and_only_by_its_own_draw(p: float) -> None:
    ln = link(Impairments(loss=p))
    n = 6000
    lost = [seq for seq in range(n) if ln.due_ticks(seq) == []]
    assert abs(len(lost) / n - p) < 4 * np.sqrt(p * (1 - p) / n)
    assert lost == [seq for seq in range(n) if unit_hash(3, 2, 5, seq, 1) < p]
    dropped = set(lost)
    kept = [seq for seq in range(n) if seq not in dropped][:200]
    assert all(ln.due_ticks(seq) == [due_tick(seq, 0.1, 0.02)] for seq in kept)


def test_duplicates_arrive_one_to_three_ticks_after_the_first_copy() -> None:
    p = 0.3
    ln = link(Impairments(duplicate=p))
    n = 6000
    gaps = []
    for seq in range(n):
        dues = ln.due_ticks(seq)
        assert dues[0] == due_tick(seq, 0.1, 0.02)
        if len(dues) == 2:
            gaps.append(dues[1] - dues[0])
            assert unit_hash(3, 2, 5, seq, 5) < p
    assert abs(len(gaps) / n - p) < 4 * np.sqrt(p * (1 - p) / n)
    assert set(gaps) == {1, 2, 3}


def test_reordered_messages_are_held_one_to_reorder_ticks() -> None:
    p, hold = 0.25, 5
    ln = link(Impairments(reorder=p, reorder_ticks=hold))
    n = 6000
    extra = [ln.due_ticks(seq)[0] - due_tick(seq, 0.1, 0.02) for seq in range(n)]
    held = [e for e in extra if e]
    assert abs(len(held) / n - p) < 4 * np.sqrt(p * (1 - p) / n)
    assert set(held) == set(range(1, hold + 1))
    # a held message is overtaken by the next ones (that is what reordering means)
    firsts = [ln.due_ticks(seq)[0] for seq in range(n)]
    assert any(firsts[i] > firsts[i + 1] for i in range(n - 1))


def test_jitter_adds_a_uniform_delay_up_to_jitter_s() -> None:
    j = 0.1
    ln = link(Impairments(jitter_s=j))
    n = 5000
    extra_ticks = [ln.due_ticks(seq)[0] - due_tick(seq, 0.1, 0.02) for seq in range(n)]
    assert set(extra_ticks) <= set(range(round(j / 0.02) + 1)) and max(extra_ticks) == round(j / 0.02)
    for seq in range(0, n, 97):
        assert ln.due_ticks(seq) == [due_tick(seq, 0.1 + j * unit_hash(3, 2, 5, seq, 2), 0.02)]


def test_draws_depend_on_the_seed_and_the_link_not_on_the_call_order() -> None:
    imp = Impairments(loss=0.3, duplicate=0.3, reorder=0.3, jitter_s=0.05)
    a, b = link(imp, seed=3), link(imp, seed=4)
    fwd = [a.due_ticks(s) for s in range(300)]
    back = [a.due_ticks(s) for s in reversed(range(300))][::-1]
    assert fwd == back
    assert fwd != [b.due_ticks(s) for s in range(300)]
    other_dir = Link(5, 2, a.schedule, 0.02, imp, 3)
    assert fwd != [other_dir.due_ticks(s) for s in range(300)]


def test_last_due_seq_is_the_newest_message_due_by_the_tick() -> None:
    ln = link(Impairments(loss=0.2, reorder=0.2))
    for tick in range(40, 200, 13):
        want = max((s for s in range(10, tick) if ln.due_ticks(s) and min(ln.due_ticks(s)) <= tick), default=None)
        assert ln.last_due_seq(tick, 9) == want


def test_reordering_is_its_own_two_draws() -> None:
    """Held iff the purpose-3 draw is below ``reorder``; held 1 + floor(u4 * reorder_ticks) ticks,
    u4 the purpose-4 draw: independent of the duplicate draw (purpose 5)."""
    p, hold = 0.4, 4
    ln = link(Impairments(reorder=p, reorder_ticks=hold, duplicate=0.5))
    dup_holds = set()
    for seq in range(3000):
        base = due_tick(seq, 0.1, 0.02)
        held = unit_hash(3, 2, 5, seq, 3) < p
        want = base + (1 + int(unit_hash(3, 2, 5, seq, 4) * hold) if held else 0)
        dues = ln.due_ticks(seq)
        assert dues[0] == want, seq
        if held and len(dues) == 2:
            dup_holds.add(dues[0] - base)
    assert dup_holds == set(range(1, hold + 1))  # duplicated messages are held by every amount too


def test_a_draw_equal_to_the_probability_is_not_an_event() -> None:
    """Drop iff u < loss (u uniform on [0, 1) gives P = loss exactly); same for reordering."""
    seq = 17
    u_loss, u_reorder = unit_hash(3, 2, 5, seq, 1), unit_hash(3, 2, 5, seq, 3)
    assert link(Impairments(loss=u_loss)).due_ticks(seq) != []
    assert link(Impairments(reorder=u_reorder)).due_ticks(seq) == [due_tick(seq, 0.1, 0.02)]


def test_last_due_seq_without_a_due_message_is_none_and_a_one_tick_link_gives_the_last_tick() -> None:
    slow = link(Impairments(), delay="10.0")  # 500 ticks: nothing sent after tick 0 is due by tick 100
    assert slow.last_due_seq(100, 0) is None
    fast = link(Impairments(), delay="0.0")  # every message is due one tick after it is sent
    assert fast.last_due_seq(50, 3) == 49
    assert fast.last_due_seq(50, 49) is None


def test_a_duplicate_draw_equal_to_the_probability_is_no_duplicate() -> None:
    """A second copy iff u5 < duplicate, as for loss and reordering (P = duplicate exactly)."""
    seq = 23
    u_dup = unit_hash(3, 2, 5, seq, 5)
    assert link(Impairments(duplicate=u_dup)).due_ticks(seq) == [due_tick(seq, 0.1, 0.02)]
    assert len(link(Impairments(duplicate=np.nextafter(u_dup, 1.0))).due_ticks(seq)) == 2


def test_the_duplicate_gap_is_its_own_draw() -> None:
    """The second copy comes 1 + floor(3 u6) ticks after the first, u6 the purpose-6 draw of
    (seed, src, dst, seq): neither the duplicate draw (5) nor any other purpose's."""
    ln = link(Impairments(duplicate=0.5))
    gaps = {}
    for seq in range(2000):
        dues = ln.due_ticks(seq)
        if len(dues) == 2:
            gaps[seq] = dues[1] - dues[0]
            assert gaps[seq] == 1 + int(3 * unit_hash(3, 2, 5, seq, 6)), seq
    assert set(gaps.values()) == {1, 2, 3} and len(gaps) > 800


def test_the_inbox_releases_messages_due_at_the_same_tick_in_the_order_they_were_pushed() -> None:
    """A delay line is first in, first out among messages due together (whatever the messages,
    here strings in decreasing order, so that ordering them by value would be seen)."""
    box: Inbox[str] = Inbox()
    for item in ("d", "c", "b", "a"):
        box.push(7, item)
    box.push(6, "z")
    assert len(box) == 5
    assert box.pop_due(6) == ["z"]
    assert box.pop_due(7) == ["d", "c", "b", "a"]
    assert len(box) == 0 and box.pop_due(100) == []
