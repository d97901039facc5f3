"""Run options on the command line: validated at the edge, passed on to every node unchanged."""

from __future__ import annotations

import argparse

import pytest

from runtime.conf import REALTIME_RT_PRIORITY, RunOptions, add_node_arguments, node_args, node_conf_from_args
from runtime.settings import Settings


def _parse(*argv: str):
    p = argparse.ArgumentParser()
    add_node_arguments(p)
    return node_conf_from_args(p.parse_args(["s.toml", "--run-id", "r", *argv]), Settings.from_env({}))


def test_options_round_trip_through_node_args() -> None:
    conf = _parse("--clock", "realtime", "--speed", "0.5", "--agent-phase", "tick", "--rt-priority", "20",
                  "--loss", "0.1", "--seed", "7")
    o = conf.options
    assert (o.clock, o.speed, o.agent_phase, o.rt_priority, o.loss) == ("realtime", 0.5, "tick", 20, 0.1)
    again = _parse(*node_args(conf)[1:])  # what the launcher passes is what the node gets
    assert again.options == o and again.seed == 7


def test_defaults() -> None:
    o = _parse().options
    assert o == RunOptions() and o.rt_priority == 0 and "--rt-priority" not in node_args(_parse())


def test_a_realtime_run_asks_for_sched_fifo_unless_told_not_to() -> None:
    rt = _parse("--clock", "realtime")
    assert rt.options.rt_priority == REALTIME_RT_PRIORITY > 0
    off = _parse("--clock", "realtime", "--rt-priority", "0")
    assert off.options.rt_priority == 0
    args = node_args(off)  # passed as 0: the node's own default must not turn FIFO back on
    assert args[args.index("--rt-priority") + 1] == "0" and _parse(*args[1:]).options.rt_priority == 0
    assert _parse("--rt-priority", "20").options.rt_priority == 0  # lockstep: no real-time loop to give it to


@pytest.mark.parametrize("flag, value", [("--rt-priority", "100"), ("--rt-priority", "-1"), ("--rt-priority", "x"),
                                         ("--speed", "0"), ("--speed", "-2"), ("--speed", "inf"), ("--speed", "nan")])
def test_bad_values_exit_2(flag: str, value: str, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        _parse(flag, value)
    assert exc.value.code == 2
    assert flag in capsys.readouterr().err
