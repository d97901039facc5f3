"""netem.faults (scheduled network faults) and netem.detect (what a receiver notices by itself)."""

from __future__ import annotations

import random

import pytest

from netem.detect import LinkDetector
from netem.faults import FaultPlan, NetFault, dump_plan, load_plan

FOLLOWERS = frozenset(range(1, 11))


def test_outside_every_window_nothing_changes() -> None:
    plan = FaultPlan([NetFault("loss", 100, 200), NetFault("delay_spike", 300, 400, value=1.0)], FOLLOWERS)
    for seq in (0, 99, 200, 299, 400, 1000):
        assert plan.apply(1, 2, seq, [seq + 3], 0.02) == [seq + 3]


def test_the_answer_is_pure_whatever_the_order_of_the_questions() -> None:
    seqs = list(range(100, 400))
    a = FaultPlan([NetFault("loss", 100, 400, seed=7)], FOLLOWERS)
    b = FaultPlan([NetFault("loss", 100, 400, seed=7)], FOLLOWERS)
    first = {s: a.apply(3, 4, s, [s + 1], 0.02) for s in seqs}
    random.Random(1).shuffle(seqs)
    assert {s: b.apply(3, 4, s, [s + 1], 0.02) for s in seqs} == first


def test_a_gilbert_elliott_burst_loses_far_more_than_its_good_state_and_in_runs() -> None:
    plan = FaultPlan([NetFault("loss", 0, 20000, seed=3)], FOLLOWERS)
    lost = [not plan.apply(1, 2, s, [s + 1], 0.02) for s in range(20000)]
    rate = sum(lost) / len(lost)
    # stationary P(bad) = p_gb / (p_gb + p_bg) = 0.15 / 0.23; loss = 0.95 P(bad) + 0.05 P(good)
    p_bad = 0.15 / 0.23
    assert rate == pytest.approx(0.95 * p_bad + 0.05 * (1 - p_bad), abs=0.03)
    runs = sum(1 for i in range(1, len(lost)) if lost[i] and not lost[i - 1])
    assert sum(lost) / runs > 5.0  # bursts: independent losses at this rate average 1 / (1 - 0.64) = 2.8 per run


def test_loss_only_on_the_chosen_links() -> None:
    plan = FaultPlan([NetFault("loss", 0, 1000, links=[[1, 2]], seed=1)], FOLLOWERS)
    assert all(plan.apply(2, 1, s, [s + 1], 0.02) == [s + 1] for s in range(1000))
    assert sum(not plan.apply(1, 2, s, [s + 1], 0.02) for s in range(1000)) > 300


def test_partition_cuts_only_follower_links_across_the_groups() -> None:
    plan = FaultPlan([NetFault("partition", 10, 20, group=[1, 2, 3])], FOLLOWERS)
    assert plan.apply(1, 5, 15, [16], 0.02) == [] and plan.apply(5, 1, 15, [16], 0.02) == []
    assert plan.apply(1, 2, 15, [16], 0.02) == [16] and plan.apply(5, 6, 15, [16], 0.02) == [16]
    assert plan.apply(11, 5, 15, [16], 0.02) == [16]  # a leader is in neither group
    assert plan.apply(1, 5, 20, [21], 0.02) == [21]  # healed


def test_delay_spike_holds_every_copy_value_seconds_longer() -> None:
    plan = FaultPlan([NetFault("delay_spike", 0, 100, value=1.0)], FOLLOWERS)
    assert plan.apply(1, 2, 50, [52, 55], 0.02) == [102, 105]


def test_duplicate_and_reorder_rates() -> None:
    dup = FaultPlan([NetFault("duplicate", 0, 5000, seed=2)], FOLLOWERS)
    copies = [len(dup.apply(1, 2, s, [s + 1], 0.02)) for s in range(5000)]
    assert sum(c == 2 for c in copies) / 5000 == pytest.approx(0.5, abs=0.03)
    reo = FaultPlan([NetFault("reorder", 0, 5000, seed=2)], FOLLOWERS)
    held = [reo.apply(1, 2, s, [s + 1], 0.02)[0] - (s + 1) for s in range(5000)]
    assert sum(h > 0 for h in held) / 5000 == pytest.approx(0.3, abs=0.03) and max(held) <= 10


def test_clock_offset_is_the_senders_and_only_in_its_window() -> None:
    plan = FaultPlan([NetFault("clock_offset", 10, 20, sender=4, value=-2.5)], FOLLOWERS)
    assert plan.clock_offset_s(4, 15) == -2.5
    assert plan.clock_offset_s(4, 20) == 0.0 and plan.clock_offset_s(3, 15) == 0.0


def test_plan_round_trips_and_a_bad_file_is_named(tmp_path) -> None:
    faults = [NetFault("loss", 1, 2, links=[[1, 2]], seed=5), NetFault("partition", 3, 4, group=[1])]
    path = tmp_path / "plan.json"
    path.write_text(dump_plan(faults))
    assert load_plan(path, FOLLOWERS).faults == tuple(faults)
    path.write_text('[{"kind": "flood", "k0": 0, "k1": 1}]')
    with pytest.raises(ValueError, match="plan.json"):
        load_plan(path, FOLLOWERS)


def test_detector_counts_gaps_copies_disorder_lateness_and_skew() -> None:
    d = LinkDetector(0.02, late_slack_s=0.3, skew_s=0.25)
    for seq in (0, 1, 2, 5, 5, 4, 6):  # 3 and 4 missing at first (gap 2), 5 twice, 4 late (reorder)
        d.released(1, seq, seq + 1, 0.04, 0.04)
    assert d.counts == {"gap": 2, "duplicate": 1, "reorder": 1}
    d.released(1, 7, 40, 0.5, 0.1)  # 0.4 s beyond its class delay
    assert d.counts["late"] == 1
    assert d.sent_time(100.0, 100.1, 0) == 100.0 and d.counts["clock"] == 0
    assert d.sent_time(97.0, 100.0, 0) == 100.0 and d.counts["clock"] == 1  # counted from receipt
    d.forget(1)  # a new incarnation: numbering starts over, no gap
    d.released(1, 900, 901, 0.04, 0.04)
    assert d.counts["gap"] == 2
    assert d.buckets()["gap"] == [[0, 2]]


def test_delay_line_counts_a_skewed_sender_in_both_clocks_and_releases_realtime_from_receipt() -> None:
    from netem.link import Impairments, Link
    from netem.node import DelayLine

    link = Link(1, 2, lambda t: 0.1, 0.02, Impairments(), 0)
    for wall in (False, True):
        line: DelayLine[str] = DelayLine({1: link}, 0.02, wall_clock=wall)
        line.push(1, 0, "a", t_send_wall=995.0, now_wall=1000.0)  # the sender's clock 5 s behind
        assert line.detect.counts["clock"] == 1
        if wall:  # released 0.1 s after receipt, not 4.9 s early
            assert line.pop_due(5, 1000.05) == [] and line.pop_due(5, 1000.11) == ["a"]  # (tick 5: its due tick)
