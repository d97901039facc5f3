"""Scenario files: the typed contract and its one-line errors."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from agent.graph import build_graph
from wire.scenario import ScenarioError, load_scenario, loads_scenario


def test_paper_scenario_loads(paper_path: Path) -> None:
    sc = load_scenario(paper_path)
    assert len(sc.follower) == 10 and len(sc.leader) == 4
    assert len(sc.delay_class) == 8 and len(sc.obstacle) == 6 and len(sc.constraint) == 2
    assert sc.control.sigma == 0.52 and sc.control.lam == 0.86


def _mutate(text: str, old: str, new: str) -> str:
    """Replace the first occurrence of ``old`` outside a comment line.

    Comments in paper.toml quote keys (``# lambda = 0.86 ...``); mutating the
    comment instead of the key would make the test pass or fail for nothing.
    """
    lines = text.split("\n")
    for i, line in enumerate(lines):
        if not line.lstrip().startswith("#") and old in line:
            lines[i] = line.replace(old, new, 1)
            return "\n".join(lines)
    raise AssertionError(f"{old!r} not found outside comments")


BAD = [
    # (old, new, expected "key: reason" fragment)
    ("duration_s = 900.0", "duration_s = 900.0\nbogus = 1", r"run\.bogus: unknown key"),
    ("duration_s = 900.0", 'duration_s = "long"', r"run\.duration_s: Expected `float`, got `str`"),
    ('kind = "planar2"', 'kind = "scara"', r"model\.kind: Invalid enum value 'scara'"),
    ('"0.18*t"', '"0.18*x"', r"obstacle\[1\]\.position\[0\]: bad expression '0\.18\*x': unknown name 'x'"),
    ('"0.18*t"', '"__import__(1)"', r"obstacle\[1\]\.position\[0\]: bad expression"),
    ("edges = [[11, 1], [12, 2]]", "edges = [[11, 1], [12, 99]]", r"delay_class\[0\]\.edges\[1\]: unknown agent id 99"),
    ("edges = [[11, 1], [12, 2]]", "edges = [[11, 1], [2, 12]]", r"delay_class\[0\]\.edges\[1\]: leader 12 cannot receive"),
    ("edges = [[11, 1], [12, 2]]", "edges = [[11, 1], [1, 1]]", r"delay_class\[0\]\.edges\[1\]: self-loop"),
    ('delay_s = "0.2*cos(t) + 0.1"', 'delay_s = "0.2*cos(8*t) + 0.1"', r"delay_class\[0\]\.delay_s: \|dT/dt\| reaches .* Assumption 2"),
    ("radius = 4.0", "radius = -4.0", r"obstacle\[0\]\.radius: must be > 0"),
    ("q0 = [15.0, 60.0]", "q0 = [15.0]", r"follower\[0\]\.q0: needs 2 numbers"),
    ("lambda = 0.86", "lambda = -0.86", r"control\.lambda: must be > 0"),
    ("lambda = 0.86", "", r"control\.lambda: missing required key"),
    ("[run]", "[runn]", r"runn: unknown key"),
]


@pytest.mark.parametrize("old, new, pattern", BAD)
def test_invalid_scenarios_name_file_and_key(paper_text: str, old: str, new: str, pattern: str) -> None:
    with pytest.raises(ScenarioError) as info:
        loads_scenario(_mutate(paper_text, old, new), "bad.toml")
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith("bad.toml: ")
    assert re.search(pattern, msg), msg


def test_follower_without_leader_path_is_rejected(paper_text: str) -> None:
    # follower 9 only listens to 5, 6, 8; cut those edges and give it nothing else
    text = _mutate(paper_text, "edges = [[5, 9], [6, 9], [8, 9]]", "edges = [[9, 10]]")
    with pytest.raises(ScenarioError, match=r"follower\[8\]: follower 9 has no path from any leader \(Assumption 1\)"):
        loads_scenario(text, "bad.toml")


def test_graph_blocks_sum(paper_path: Path) -> None:
    g = build_graph(load_scenario(paper_path))
    import numpy as np

    np.testing.assert_allclose(sum(g.L1_classes), g.L1)
    np.testing.assert_allclose(sum(g.L2_classes), g.L2)
    np.testing.assert_allclose(g.LA.sum(axis=1), 0.0)  # Laplacian rows sum to zero
    W = g.containment_matrix()
    assert np.all(W >= -1e-12)
    np.testing.assert_allclose(W.sum(axis=1), 1.0)  # convex weights: targets lie in the hull


def test_cli_bad_scenario_exits_2_one_line(tmp_path: Path, paper_text: str) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(_mutate(paper_text, "radius = 4.0", "radius = 'big'"))
    out = tmp_path / "run"
    out.mkdir()
    (out / "summary.json").write_text("{\"kept\": true}")
    proc = subprocess.run([sys.executable, "-m", "corral.cli", "run", str(bad), "--out", str(out), "--transport", "inproc"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    assert f"{bad}: obstacle[0].radius: Expected `float`, got `str`" in lines[0]
    # nothing already recorded is lost
    assert (out / "summary.json").read_text() == "{\"kept\": true}"


def test_parameter_box_must_keep_inertia_positive_definite(paper_text: str) -> None:
    text = _mutate(paper_text, "param_bounds = [[0.9, 1.5], [0.0, 0.2], [0.2, 0.6]]",
                   "param_bounds = [[0.5, 2.0], [0.0, 0.3], [0.15, 1.0]]")
    with pytest.raises(ScenarioError, match=r"model\.param_bounds: the box contains .* not positive definite"):
        loads_scenario(text, "bad.toml")
    text = _mutate(paper_text, "param_bounds = [[0.9, 1.5], [0.0, 0.2], [0.2, 0.6]]",
                   "param_bounds = [[0.9, 1.2], [0.0, 0.2], [0.2, 0.6]]")
    with pytest.raises(ScenarioError, match=r"model\.param_bounds: does not contain model\.true_params"):
        loads_scenario(text, "bad.toml")


@pytest.mark.parametrize("old, new, key", [
    ('delay_s = "0.2*cos(t) + 0.1"', 'delay_s = "0.1 + 10 ** (10 ** (10 ** t))"', "delay_class[0].delay_s"),
    ('position = ["60 + 45*cos(pi - pi*t/600) - 10"', 'position = ["10 ** (10 ** (10 ** (t/100)))"', "leader[0].position[0]"),
])
def test_expressions_that_overflow_float64_are_one_line_errors(paper_text: str, old: str, new: str, key: str) -> None:
    """A delay or a path that leaves float64 during the run is rejected at load, naming the key."""
    text = paper_text.replace(old, new, 1)
    assert text != paper_text
    with pytest.raises(ScenarioError) as exc:
        loads_scenario(text, "x.toml")
    msg = str(exc.value)
    assert msg.startswith("x.toml: ") and key in msg and "\n" not in msg
    assert "cannot be evaluated" in msg or "not finite" in msg


@pytest.mark.parametrize("old, new, message", [
    ("duration_s = 900.0", 'duration_s = "long"', "bad.toml: run.duration_s: Expected `float`, got `str`"),
    ("[run]", "[runn]", "bad.toml: runn: unknown key"),
    ("q0 = [15.0, 60.0]", 'q0 = [15.0, "a"]', "bad.toml: follower[0].q0[1]: Expected `float`, got `str`"),
])
def test_the_error_is_exactly_file_key_reason(paper_text: str, old: str, new: str, message: str) -> None:
    """The whole line, not a fragment: no stray dot before the key, no empty key field."""
    with pytest.raises(ScenarioError) as info:
        loads_scenario(_mutate(paper_text, old, new), "bad.toml")
    assert str(info.value) == message


def test_errors_without_a_key_have_no_empty_key_field() -> None:
    with pytest.raises(ScenarioError) as info:
        loads_scenario("= 1", "bad.toml")
    assert str(info.value).startswith("bad.toml: not valid TOML: ")
    with pytest.raises(ScenarioError) as info:
        loads_scenario(b"\xff\xfe", "bad.toml")
    assert str(info.value) == "bad.toml: not UTF-8 text"
    with pytest.raises(ScenarioError) as info:
        loads_scenario("", "bad.toml")  # the root table misses [run] first
    assert str(info.value) == "bad.toml: run: missing required key"
