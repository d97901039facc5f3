"""The receiver-side delay line releases exactly what the in-process inbox releases."""

from __future__ import annotations

import math
import random

import pytest

from netem.link import Impairments, Inbox
from netem.node import DelayLine
from netem.schedule import due_tick
from netem.topology import build_links
from wire.scenario import load_scenario


@pytest.fixture(scope="module")
def paper():
    return load_scenario("scenarios/paper.toml")


@pytest.mark.parametrize("imp", [Impairments(), Impairments(loss=0.1, duplicate=0.1, reorder=0.1, jitter_s=0.02)])
@pytest.mark.parametrize("dst", [1, 9])
def test_same_releases_as_inproc_inbox_in_any_arrival_order(paper, imp: Impairments, dst: int) -> None:
    dt = paper.run.control_period_s
    links = [ln for _, ln in build_links(paper, imp) if ln.dst == dst]
    line: DelayLine[tuple[int, int]] = DelayLine({ln.src: ln for ln in links}, dt)
    ref: Inbox[tuple[int, int]] = Inbox()
    rng = random.Random(7)
    n = 400
    pending: list[tuple[int, int]] = []
    for k in range(n):
        for ln in links:  # reference: pushed in order, as corral.inproc does
            for due in ln.due_ticks(k, ln.schedule(k * dt)):
                ref.push(due, (ln.src, k))
            pending.append((ln.src, k))
        rng.shuffle(pending)  # the bus may deliver in any order before the tick that needs them
        for src, seq in pending:
            line.push(src, seq, (src, seq), 0.0)
        pending.clear()
        assert line.complete_through(k + 1)
        got = sorted(line.pop_due(k, 0.0))
        want = sorted(ref.pop_due(k))
        assert got == want, k
    c = line.counters()
    assert c["received"] == n * len(links)
    if imp.any:
        assert c["dropped"] > 0 and c["duplicated"] > 0
    else:
        assert c["dropped"] == 0 == c["duplicated"]
        # every delay is the configured one rounded up to the control grid (>= 1 tick)
        for src, seq, configured, tick_delay, _ in line.records:
            assert tick_delay == pytest.approx((due_tick(int(seq), configured, dt) - seq) * dt, abs=1e-12)
            assert 0.0 <= tick_delay - configured < dt + 1e-12 or configured < dt
        assert line.stats.tick_err_max_s < dt + 1e-12


def test_watermark_waits_for_gaps(paper) -> None:
    dt = paper.run.control_period_s
    links = {ln.src: ln for _, ln in build_links(paper) if ln.dst == 9}
    line: DelayLine[int] = DelayLine(links, dt)
    assert line.complete_through(0)  # nothing can be due at tick 0
    assert not line.complete_through(1)
    for src in links:
        line.push(src, 0, 0, 0.0)
        line.push(src, 2, 2, 0.0)
    assert line.complete_through(1) and not line.complete_through(3)
    assert sorted(line.missing(3)) == sorted(links)
    for src in links:
        line.push(src, 1, 1, 0.0)
    assert line.complete_through(3)
    assert not line.push(12345, 0, 0, 0.0)  # not an in-neighbour
    assert line.counters()["unknown_sender"] == 1


def test_wall_clock_delay_record(paper) -> None:
    dt = paper.run.control_period_s
    links = {ln.src: ln for _, ln in build_links(paper) if ln.dst == 1}
    line: DelayLine[int] = DelayLine(links, dt, speed=10.0)
    src = next(iter(links))
    line.push(src, 0, 0, t_send_wall=100.0)
    due = links[src].due_ticks(0)[0]
    assert line.pop_due(due - 1, 100.0) == []
    assert line.pop_due(due, 100.0 + due * dt / 10.0) == [0]
    _, _, configured, tick_delay, wall_delay = line.records[0]
    assert math.isclose(wall_delay, tick_delay, rel_tol=1e-9)
    assert line.late == 0


def test_wall_clock_release_counts_from_the_actual_send_time(paper) -> None:
    dt, speed = paper.run.control_period_s, 10.0
    links = {ln.src: ln for _, ln in build_links(paper) if ln.dst == 1}
    line: DelayLine[int] = DelayLine(links, dt, speed=speed, wall_clock=True)
    src = next(iter(links))
    due = links[src].due_ticks(5)[0]
    t_send = 1000.0 + 0.123  # sent late: the release follows the actual send time
    line.push(src, 5, 5, t_send)
    release = t_send + (due - 5) * dt / speed
    assert line.pop_due(10**6, release - 1e-6) == []  # any tick: the wall clock's time has not come
    assert line.pop_due(due, release) == [5]
    _, _, configured, _, wall_delay = line.records[0]
    assert 0.0 <= wall_delay - configured < dt + 1e-9


def test_wall_clock_release_also_waits_for_the_due_tick(paper) -> None:
    """A receiver behind its schedule, or a world that slipped: the wall time of a message has come
    before its due tick.  It waits for that tick -- the delay in simulated time is never shorter than
    the link's T(t) -- and is then released, not counted late, in the order of the ticks."""
    dt, speed = paper.run.control_period_s, 10.0
    links = {ln.src: ln for _, ln in build_links(paper) if ln.dst == 1}
    line: DelayLine[int] = DelayLine(links, dt, speed=speed, wall_clock=True)
    src = next(iter(links))
    dues = {seq: links[src].due_ticks(seq)[0] for seq in (5, 6)}
    assert all(due > seq for seq, due in dues.items())
    line.push(src, 5, 5, 1000.0)
    line.push(src, 6, 6, 1000.0 + dt / speed)
    late_wall = 1000.0 + 100.0  # long after both wall times
    assert line.pop_due(5, late_wall) == []  # the receiver steps tick 5: neither message is due in ticks
    assert line.pop_due(dues[5] - 1, late_wall) == []
    got = line.pop_due(dues[5], late_wall)
    assert got == ([5, 6] if dues[6] <= dues[5] else [5])
    assert line.pop_due(max(dues.values()), late_wall) == ([] if dues[6] <= dues[5] else [6])
    assert line.late == 0
    assert line.counters()["pending"] == 0
    for rec in line.records:  # in simulated time, every delay at least the configured one
        assert rec[3] >= rec[2] - 1e-12
