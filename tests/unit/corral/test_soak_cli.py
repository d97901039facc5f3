"""corral soak's command line: durations, refusals (exit 2, one line)."""

from __future__ import annotations

from pathlib import Path

import pytest

from corral.soak_cli import main, parse_duration

PAPER = Path(__file__).resolve().parents[3] / "scenarios" / "paper.toml"


def test_durations() -> None:
    assert parse_duration("2h") == 7200.0 and parse_duration("90m") == 5400.0
    assert parse_duration("60s") == 60.0 and parse_duration("12.5") == 12.5
    for bad in ("", "-5s", "2d", "1h30m", "0"):
        with pytest.raises(ValueError, match="--duration"):
            parse_duration(bad)


@pytest.mark.parametrize("argv, words", [
    (["--clock", "lockstep", "--nemesis", "kill"], "needs --clock realtime"),
    (["--nemesis", "kill,flood"], "flood"),
    (["--duration", "10s"], "too short"),
    (["--duration", "forever"], "--duration"),
])
def test_refusals_are_one_line_exit_2(tmp_path, capsys, argv, words) -> None:
    assert main([str(PAPER), "--out", str(tmp_path / "o")] + argv) == 2
    err = capsys.readouterr().err
    assert words in err and err.count("\n") == 1 and "Traceback" not in err
