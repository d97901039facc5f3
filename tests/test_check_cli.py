"""``corral check``: exit status, the margins table, passages, impossible scenarios, bad input."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from corral.check_cli import main

CROSSING = Path(__file__).parent / "data" / "crossing.toml"


def test_paper_prints_margins_and_passages(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scenarios/paper.toml"]) == 0
    out = capsys.readouterr().out
    assert "observer_bound_N_max" in out and "standoff_max_units" in out
    assert "ob2 / q1<=106" in out and "possible" in out


def test_json_has_the_interface_fields(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scenarios/squeeze.toml", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert set(res) >= {"margins", "passages", "impossible", "reason"}
    # the piston's top at t = 120 s: -19.5 - 20 e^-6 + 30, beyond the wall y = 10
    gap = 10.0 - (-19.5 - 20.0 * math.exp(-6.0) + 30.0)
    assert res["passages"][0]["where"].startswith("piston / y<=10")
    assert res["passages"][0]["gap"] == pytest.approx(gap, abs=1e-3) and res["passages"][0]["t_s"] == pytest.approx(120.0)


def test_impossible_scenario_exits_1(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "inside.toml"
    bad.write_text(CROSSING.read_text().replace("q0 = [0.0, 0.3]", "q0 = [8.0, 0.3]"))
    assert main([str(bad)]) == 1
    assert "impossible" in capsys.readouterr().out


def test_bad_input_is_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(CROSSING.read_text().replace('ecbf_alpha = [1.0, 0.25]', 'ecbf_alpha = [1.0, 2.0]'))
    assert main([str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "safety.ecbf_alpha" in err and "complex poles" in err
