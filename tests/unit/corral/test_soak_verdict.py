"""corral.soak.verdict on hand-made evidence: detection, min s, recovery, misses, invariants."""

from __future__ import annotations

import numpy as np

from corral.soak.schedule import Fault
from corral.soak.verdict import Evidence, fault_rows, invariants, rss_growth

DT = 0.02


def evidence(**kw) -> Evidence:
    t = np.arange(0.0, 30.0, 0.2)
    s = np.full((len(t), 2, 3), 10.0)
    err = np.full((len(t), 2), 0.01)
    base = dict(faults=[Fault("kill", "agent-1", 10.0, 11.0), Fault("loss", "links", 20.0, 22.0)], dt=DT,
                duration_s=30.0, t=t, s=s, err=err,
                timeline=[[int(10.1 / DT), "lost", "agent-1"], [int(13.0 / DT), "rejoined", "agent-1"]],
                detections={"gap": {21: 4}}, segments=[{"path": "recording.mcap", "messages": 10, "complete": True}],
                summary={"violations": 0, "min_s": {}, "containment_error": {}, "status": "ok", "failure": None})
    base.update(kw)
    return Evidence(**base)


def test_a_clean_soak_holds_every_invariant() -> None:
    ev = evidence()
    rows = fault_rows(ev)
    ok, violations = invariants(ev, rows)
    assert all(ok.values()) and violations == []
    assert [r["detected"] for r in rows] == [True, True]
    assert rows[0]["rejoin_s"] == 2.0


def test_min_s_recovery_and_misses_per_window() -> None:
    ev = evidence()
    ev.s[(ev.t >= 10.4) & (ev.t <= 10.6)] = 3.0  # a dip during the kill
    ev.s[(ev.t > 12.0) & (ev.t < 12.5)] = 5.0  # and after it
    ev.err[(ev.t >= 11.0) & (ev.t < 14.0)] = 0.3  # the error back below 0.05 at t = 14.0: 3.0 s after the heal
    ev.per_s = {"stale": {10: 7, 11: 2, 12: 100}, "world_miss": {10: 1}}
    row = fault_rows(ev)[0]
    assert row["min_s_during"] == 3.0 and row["min_s_after"] == 5.0
    assert row["recovery_s"] == 3.0
    assert row["misses_during"] == 10  # seconds 10 and 11 of the window [10, 11]: 7 + 2 + 1


def test_undetected_fault_s_below_zero_nan_and_unreadable_recording_are_named() -> None:
    ev = evidence(detections={}, segments=[{"path": "recording.mcap", "messages": 0, "error": "EndOfFile"}])
    ev.s[50, 1, 2] = -0.5
    ev.err[60, 0] = np.nan
    ok, violations = invariants(ev, fault_rows(ev))
    assert not ok["all_detected"] and not ok["s_positive"] and not ok["finite"] and not ok["recording_readable"]
    assert any("loss on links at t = 20.0 s not detected" in v for v in violations)
    assert any("min s = -0.5" in v for v in violations)


def test_a_kill_that_never_rejoins_is_a_stall_and_a_long_watchdog_brake_too() -> None:
    ev = evidence(timeline=[[int(10.1 / DT), "lost", "agent-1"], [int(15.0 / DT), "watchdog_on", "agent-2"],
                            [int(19.0 / DT), "watchdog_off", "agent-2"]])
    ok, violations = invariants(ev, fault_rows(ev))
    assert not ok["no_stall"]
    assert any("agent-1 restarted" in v and "never" in v for v in violations)
    assert any("agent-2 braked by the watchdog 4.0 s" in v for v in violations)


def test_rss_growth_per_pid_from_the_warm_up_on() -> None:
    rss = {"agent-1": [[0.0, 50.0, 1], [10.0, 80.0, 1], [20.0, 85.0, 1], [21.0, 60.0, 2], [30.0, 200.0, 2]],
           "world": [[0.0, 10.0, 3], [10.0, 100.0, 3], [30.0, 101.0, 3]]}
    assert rss_growth(rss, t_from=10.0) == {"agent-1": 140.0, "world": 1.0}
    ev = evidence(rss=rss, rss_from_wall=10.0)
    ok, violations = invariants(ev, fault_rows(ev))
    assert not ok["rss_bounded"] and violations == ["rss_bounded: agent-1 RSS grew 140 MB"]


def test_a_world_tick_published_seconds_late_is_a_stall() -> None:
    ev = evidence(summary={"violations": 0, "min_s": {}, "containment_error": {}, "status": "ok", "failure": None,
                           "processes": {"world": {"stats": {"jitter_max_us": 4.5e6}}}})
    ok, violations = invariants(ev, fault_rows(ev))
    assert not ok["no_stall"] and violations == ["no_stall: the world published a tick 4.5 s late"]


def test_a_world_behind_its_clock_notes_the_kill_at_the_schedule_tick() -> None:
    """The world was 3 s behind when agent-1's token vanished: its own tick is before the kill (7.1 s),
    the run's schedule tick inside it (10.1 s); the kill is detected by the schedule tick."""
    behind = [[int(7.1 / DT), "lost", "agent-1", int(10.1 / DT)], [int(10.0 / DT), "rejoined", "agent-1", int(13.0 / DT)]]
    row = fault_rows(evidence(timeline=behind))[0]
    assert row["detected"] and row["rejoin_s"] == 2.0
    # the control: the same entries without a schedule tick (the world's own ticks only) miss it
    assert not fault_rows(evidence(timeline=[x[:3] for x in behind]))[0]["detected"]


def test_a_watchdog_stall_belongs_to_the_fault_on_the_schedule() -> None:
    """agent-1 braked 4 s (world ticks) from a pause at 10-11 s on the schedule, noted by a world 2 s behind:
    the pause's own brake, not a stall; without the schedule tick it would start before the pause."""
    faults = [Fault("pause", "agent-1", 10.0, 11.0)]
    marks = [[int(8.2 / DT), "watchdog_on", "agent-1", int(10.2 / DT)], [int(12.4 / DT), "watchdog_off", "agent-1", int(14.4 / DT)]]
    ok, violations = invariants(ev := evidence(faults=faults, timeline=marks), fault_rows(ev))
    assert ok["no_stall"], violations
    ok, violations = invariants(ev := evidence(faults=faults, timeline=[x[:3] for x in marks]), fault_rows(ev))
    assert not ok["no_stall"] and any("agent-1 braked by the watchdog" in v for v in violations)


def test_a_loss_noted_in_the_kills_own_tick_is_detected_and_one_tick_earlier_is_not() -> None:
    kill = Fault("kill", "agent-1", 16.167, 17.0)
    same_tick = evidence(faults=[kill], timeline=[[int(16.16 / DT + 0.5), "lost", "agent-1"]])
    assert fault_rows(same_tick)[0]["detected"]  # tick 808 holds t = 16.167
    before = evidence(faults=[kill], timeline=[[int(16.14 / DT + 0.5), "lost", "agent-1"]])
    assert not fault_rows(before)[0]["detected"]  # tick 807 ended before the kill
