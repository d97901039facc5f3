"""``corral design`` end to end on a small scenario: JSON contract, --write, errors."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest

from corral.design.cli import main, replace_gains

SMALL = """\
name = "small"
[run]
duration_s = 60.0
control_period_s = 0.01
seed = 3
[model]
kind = "pointmass"
true_params = [1.0, 0.0, 0.0]
nominal_params = [1.0, 0.0, 0.0]
[control]
sigma = 0.5   # keep me
lambda = 0.8
K = 10.0
Xi = 0.05
[[leader]]
id = 11
position = ["cos(0.1*t)", "sin(0.1*t)"]
[[leader]]
id = 12
position = ["cos(0.1*t) + 1", "sin(0.1*t)"]
[[follower]]
id = 1
q0 = [0.0, 0.0]
[[follower]]
id = 2
q0 = [0.0, 0.0]
[[follower]]
id = 3
q0 = [0.0, 0.0]
[[delay_class]]
name = "a"
edges = [[11, 1], [12, 2], [1, 3]]
delay_s = "0.3 + 0.1*sin(t)"
noise_s = 0.05
[[delay_class]]
name = "b"
edges = [[2, 1], [3, 2], [2, 3]]
delay_s = "0.2 + 0.1*cos(0.5*t)"
"""


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("design") / "small.toml"
    p.write_text(SMALL)
    return p


def test_json_contract(small, capsys) -> None:
    # through the top-level dispatcher, in-process (a subprocess would re-import cvxpy)
    from corral.cli import main as corral_main

    code = corral_main(["design", str(small), "--json", "--sigma", "3.0", "--lambda", "0.4", "--rtol", "0.05"])
    assert code == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.strip()]
    assert len(lines) == 1
    r = json.loads(lines[0])
    for key in ("phi", "gamma", "paper_conditions", "gains", "recommended", "solve_s"):
        assert key in r
    assert r["phi"] >= r["phi_sampled"] and r["gamma"] >= r["gamma_sampled"]
    assert r["gains"]["sigma"] == 3.0 and r["gains"]["lambda"] == 0.4
    for name, v in r["paper_conditions"].items():
        assert v["feasible"] is False and v["reason"], name
    # 3.0 * phi is far beyond the certified product; the recommendation is certified with margin
    c_star = r["certificate"]["c_star"]
    assert r["gains"]["certified"] is (3.0 * r["phi"] <= c_star)
    assert r["gains"]["max_phi"] == pytest.approx(c_star / 3.0)
    rec = r["recommended"]
    assert rec["max_phi"] == pytest.approx(rec["safety_factor"] * r["phi"])
    assert rec["sigma"] * r["phi"] <= c_star


def test_write_keeps_comments(small, tmp_path, capsys) -> None:
    out = tmp_path / "out.toml"
    assert main([str(small), "--no-paper", "--rtol", "0.1", "--write", str(out)]) == 0
    text = out.read_text()
    assert "# keep me" in text
    data = tomllib.loads(text)
    ref = tomllib.loads(SMALL)
    assert {k: v for k, v in data.items() if k != "control"} == {k: v for k, v in ref.items() if k != "control"}
    assert data["control"]["K"] == 10.0
    human = capsys.readouterr().out
    assert "certified" in human and "recommended" in human
    # whatever was written is certified: run again on the written file
    assert main([str(out), "--no-paper", "--rtol", "0.2", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["gains"]["certified"] is True


def test_replace_gains_only_in_control() -> None:
    text = "[a]\nsigma = 1\n[control]\nsigma = 0.5 # c\nlambda=0.8\n[b]\nlambda = 2\n"
    out = replace_gains(text, 0.25, 0.125)
    assert out == "[a]\nsigma = 1\n[control]\nsigma = 0.25 # c\nlambda=0.125\n[b]\nlambda = 2\n"
    with pytest.raises(ValueError):
        replace_gains("[control]\nsigma = 1\n", 1.0, 1.0)


def test_bad_scenario_one_line(tmp_path, capsys) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(SMALL.replace("lambda = 0.8", "lambda = -1"))
    assert main([str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err
    assert err.startswith(str(bad)) and "control.lambda" in err
    assert main([str(tmp_path / "missing.toml")]) == 2
    assert main([str(bad), "--sigma", "-1"]) == 2
