"""corral.soak.schedule: seeded, disjoint windows, every fault healed before the next and before the end."""

from __future__ import annotations

from pathlib import Path

import pytest

from corral.soak.schedule import KINDS, TAIL_S, WARMUP_S, build_schedule, delay_bound_s, net_plan, parse_nemeses
from wire.scenario import load_scenario

PAPER = Path(__file__).resolve().parents[3] / "scenarios" / "paper.toml"


@pytest.fixture(scope="module")
def sc():
    return load_scenario(PAPER)


def test_sixty_seconds_hold_every_nemesis_once_both_pauses_and_all_heal_in_time(sc) -> None:
    faults = build_schedule(1, 60.0, parse_nemeses("all"), sc)
    kinds = [f.kind for f in faults]
    assert sorted(set(kinds)) == sorted(KINDS) and kinds.count("pause") == 2 and len(faults) == len(KINDS) + 1
    assert {f.target for f in faults if f.kind == "pause"} >= {"leaders"}
    assert faults[0].t_start >= WARMUP_S and faults[-1].t_end <= 60.0 - TAIL_S
    for a, b in zip(faults, faults[1:]):
        assert a.t_start < a.t_end < b.t_start  # healed, then settle time, then the next


def test_same_seed_same_schedule_other_seed_other_one(sc) -> None:
    n = parse_nemeses("all")
    assert build_schedule(5, 120.0, n, sc) == build_schedule(5, 120.0, n, sc)
    assert build_schedule(5, 120.0, n, sc) != build_schedule(6, 120.0, n, sc)


def test_a_long_soak_repeats_the_cycle_with_thirty_second_slots(sc) -> None:
    faults = build_schedule(2, 3600.0, ["kill", "loss"], sc)
    assert len(faults) == 118  # (3600 - 11) // 30 = 119 slots, rounded down to whole cycles of the 2 kinds
    assert all(b.t_start - a.t_start == pytest.approx((3600 - WARMUP_S - TAIL_S) / 118, abs=2e-3) for a, b in zip(faults, faults[1:]))


def test_bad_nemesis_and_too_short_duration_are_one_line_errors(sc) -> None:
    with pytest.raises(ValueError, match="flood"):
        parse_nemeses("kill,flood")
    with pytest.raises(ValueError, match="too short"):
        build_schedule(1, 20.0, parse_nemeses("all"), sc)


def test_spike_beyond_phi_and_net_plan_in_ticks(sc) -> None:
    faults = build_schedule(3, 60.0, parse_nemeses("delay_spike,clock_offset,partition,garbage"), sc)
    spike = next(f for f in faults if f.kind == "delay_spike")
    assert spike.value > delay_bound_s(sc) and spike.links and all(e[1] == int(spike.target.split("-")[1])
                                                                    for e in spike.links)
    plan = net_plan(faults, 0.02, 3)
    assert [p.kind for p in plan] == [f.kind for f in faults if f.kind != "garbage"]
    off = next(p for p in plan if p.kind == "clock_offset")
    f = next(f for f in faults if f.kind == "clock_offset")
    assert off.sender == int(f.target.split("-")[1]) and off.k0 * 0.02 >= f.t_start - 0.02 and off.k1 * 0.02 >= f.t_end


@pytest.mark.parametrize("duration", [60.0, 180.0])
def test_every_kill_leaves_its_restart_room_to_rejoin(sc, duration) -> None:
    """A kill late in the run left its restart no time to rejoin (seen: seed 2, 180 s, kill at 163 s)."""
    from corral.soak.schedule import KILL_ROOM_S

    for seed in range(8):  # seed 2 at 180 s put its kill in the last slot before the fix
        faults = build_schedule(seed, duration, parse_nemeses("all"), sc)
        assert sorted({f.kind for f in faults}) == sorted(KINDS)
        for f in faults:
            if f.kind == "kill":
                assert f.t_end <= duration - KILL_ROOM_S, (seed, f)
        for a, b in zip(faults, faults[1:]):
            assert a.t_end < b.t_start
