"""Scenario files: the typed contract and its one-line errors."""

from __future__ import annotations

import itertools
import re
import subprocess
import sys
from pathlib import Path

import pytest

from plant.graph import build_graph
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


# -- every rule at its edge: accepted on it, one line naming the key just beyond it --------------------
# (written for mutants of wire.scenario; a small scenario keeps each load cheap)

SMALL = """
{top}
[run]
duration_s = 10.0
control_period_s = 0.02
{run}
[model]
kind = "pointmass"
true_params = [1.0, 0.0, 0.0]
nominal_params = [1.0, 0.0, 0.0]
{model}
[control]
sigma = 1.0
lambda = 1.0
K = 1.0
Xi = 1.0
{control}
[safety]
{safety}
[[leader]]
id = 1
position = ["t", "0"]
[[follower]]
id = 2
q0 = [0.0, 0.0]
{follower}
[[follower]]
id = 3
q0 = [2.0, 0.0]
[[delay_class]]
edges = [[1, 2], [1, 3]]
delay_s = "0.1"
{delay}
{tail}
"""


def small(sub: tuple[str, str] | None = None, **parts: str) -> str:
    """SMALL with lines added to its tables and, with ``sub``, one line replaced."""
    keys = ("top", "run", "model", "control", "safety", "follower", "delay", "tail")
    text = SMALL.format(**{k: parts.get(k, "") for k in keys})
    if sub is not None:
        assert sub[0] in text
        text = text.replace(sub[0], sub[1], 1)
    return text


EDGES_OK = [
    {"run": "plant_substeps = 1"},
    {"run": "", "top": "", "tail": ""},
    {"model": "nominal_noise = 0.0"},
    {"model": "param_bounds = [[0.5, 2.0], [0.0, 0.0], [-1.0, 1.0]]"},  # lo == hi is a box
    {"control": "tau_max = 1e12"},
    {"safety": "[safety.obcbf]\nk1 = 100.0"},  # k1 dt = 2: the edge of the discrete observer's stability
    {"safety": "k1 = 100.0"},  # the same key in [safety] itself (the layout of earlier files)
    {"safety": "ecbf_alpha = [2.0, 1.0]"},  # alpha1^2 = 4 alpha0: a double real pole
    {"safety": "gp_window = 2\ngp_beta = 0.0\ngp_noise = 0.0\n[safety.obcbf]\nl_delta = 0.0\neps0 = 0.0"},
    {"follower": "dq0 = [1.0, -1.0]"},
    {"delay": 'noise_s = 0.0\nnoise_rate = 0.0'},
    {"sub": ('delay_s = "0.1"', 'delay_s = "0.5 + 0.9*t"')},  # |dT/dt| = 0.9 < 1
    {"sub": ("edges = [[1, 2], [1, 3]]", "edges = [[1, 2], [2, 3]]")},  # follower 3 reached through 2
    {"tail": '[[obstacle]]\nid = 9\nposition = ["5", "5"]\nradius = 1e-3\n[[constraint]]\na = [0.0, 1.0]\nb = -1e12'},
]


@pytest.mark.parametrize("parts", EDGES_OK)
def test_scenarios_on_the_edge_of_each_rule_load(parts: dict) -> None:
    sc = loads_scenario(small(**parts), "x.toml")
    assert sc.dof == 2 and sc.leader_ids == [1] and sc.follower_ids == [2, 3]


EDGES_BAD = [
    ({"run": "plant_substeps = 0"}, "run.plant_substeps: must be >= 1"),
    ({"sub": ("duration_s = 10.0", "duration_s = 0.01")}, "run.control_period_s: longer than run.duration_s"),
    ({"sub": ("duration_s = 10.0", "duration_s = 1.5e7")}, "run.duration_s: 1.5e+07 s is longer than 1e+07 s"),
    ({"sub": ("duration_s = 10.0", "duration_s = -1.0")}, "run.duration_s: must be > 0, got -1.0"),
    ({"sub": ("control_period_s = 0.02", "control_period_s = 5e-9")},
     "run.control_period_s: 2e+09 ticks, more than 1e+09"),
    ({"sub": ("K = 1.0", "K = 0.0")}, "control.K: must be > 0, got 0.0"),
    ({"sub": ("lambda = 1.0", "lambda = -2.0")}, "control.lambda: must be > 0, got -2.0"),
    ({"control": "tau_max = 1.1e12"}, "control.tau_max: must be at most 1e+12 in magnitude, got 1.1e+12"),
    ({"sub": ("Xi = 1.0", "Xi = nan")}, "control.Xi: must be finite, got nan"),
    ({"sub": ("Xi = 1.0", "Xi = -inf")}, "control.Xi: must be finite, got -inf"),
    ({"model": "nominal_noise = -0.1"}, "model.nominal_noise: must be >= 0, got -0.1"),
    ({"model": "param_bounds = [[0.5, 2.0], [0.0, 0.0]]"}, "model.param_bounds: needs 3 [lo, hi] pairs"),
    ({"model": "param_bounds = [[2.0, 0.5], [0.0, 0.0], [-1.0, 1.0]]"},
     "model.param_bounds[0]: must be [lo, hi] with lo <= hi"),
    ({"model": "param_bounds = [[0.5, 2.0], [0.0, 0.0, 1.0], [-1.0, 1.0]]"},
     "model.param_bounds[1]: must be [lo, hi] with lo <= hi"),
    ({"model": "param_bounds = [[0.5, 2.0], [0.0, inf], [-1.0, 1.0]]"},
     "model.param_bounds[1]: must be [lo, hi] with lo <= hi"),
    ({"model": "param_bounds = [[0.0, 2.0], [0.0, 0.0], [-1.0, 1.0]]"},
     "model.param_bounds: the box contains [0.0, 0.0, -1.0], whose inertia is not positive definite (Property 2)"),
    ({"model": "param_bounds = [[1.5, 2.0], [0.0, 0.0], [-1.0, 1.0]]"},
     "model.param_bounds: does not contain model.true_params [1.0, 0.0, 0.0]"),
    ({"safety": "[safety.obcbf]\nk1 = 101.0"},
     "safety.obcbf.k1: k1 * control_period_s = 2.02 > 2: the discretised observer (53) diverges"),
    ({"safety": "k1 = 0.0"}, "safety.obcbf.k1: must be > 0, got 0.0"),  # moved from [safety] on load
    ({"safety": "k1 = 1.0\n[safety.obcbf]\nk1 = 2.0"}, "safety.k1: set both in [safety] and in [safety.obcbf]"),
    ({"safety": "[safety.obcbf]\nsqueeze = true"}, "safety.obcbf.squeeze: unknown key"),
    ({"safety": "ecbf_alpha = [2.0, 1.01]"},
     ("safety.ecbf_alpha: [2.0, 1.01] has complex poles (needs alpha1^2 >= 4 alpha0): "
      "h'' + alpha1 h' + alpha0 h >= 0 would let h overshoot below 0")),
    ({"safety": "ecbf_alpha = [2.0]"}, "safety.ecbf_alpha: must be two positive numbers [alpha1, alpha0]"),
    ({"safety": "ecbf_alpha = [2.0, 0.0]"}, "safety.ecbf_alpha: must be two positive numbers [alpha1, alpha0]"),
    ({"safety": "ecbf_alpha = [nan, 1.0]"}, "safety.ecbf_alpha: must be two positive numbers [alpha1, alpha0]"),
    ({"safety": "gp_window = 1"}, "safety.gp_window: must be >= 2"),
    ({"safety": "[safety.obcbf]\nl_delta = -1.0"}, "safety.obcbf.l_delta: must be >= 0, got -1.0"),
    ({"safety": "gp_noise = -1.0"}, "safety.gp_noise: must be >= 0, got -1.0"),
    ({"safety": "gp_lengthscale = 0.0"}, "safety.gp_lengthscale: must be > 0, got 0.0"),
    ({"follower": "dq0 = [1.0]"}, "follower[0].dq0: needs 2 numbers, got 1"),
    ({"follower": "dq0 = [1.0, inf]"}, "follower[0].dq0[1]: must be finite, got inf"),
    ({"sub": ("q0 = [0.0, 0.0]", "q0 = [0.0, -1e13]")},
     "follower[0].q0[1]: must be at most 1e+12 in magnitude, got -1e+13"),
    ({"sub": ('delay_s = "0.1"', 'delay_s = "0.5 + t"')},
     "delay_class[0].delay_s: |dT/dt| reaches 1 >= 1, which breaks Assumption 2 (messages would overtake each other)"),
    ({"sub": ("edges = [[1, 2], [1, 3]]", "edges = [[1, 2], [2, 3], [3, 2], [2, 2]]")}, "delay_class[0].edges[3]: self-loop"),
    ({"sub": ("edges = [[1, 2], [1, 3]]", "edges = [[1, 2]]")},
     "follower[1]: follower 3 has no path from any leader (Assumption 1)"),
    ({"delay": "noise_s = -0.1"}, "delay_class[0].noise_s: must be >= 0, got -0.1"),
    ({"delay": "noise_rate = -0.1"}, "delay_class[0].noise_rate: must be >= 0, got -0.1"),
    ({"tail": '[[delay_class]]\nedges = []\ndelay_s = "0.1"'},
     "delay_class[1].edges: a delay class needs at least one edge"),
    ({"tail": '[[delay_class]]\nedges = [[1, 2, 3]]\ndelay_s = "0.1"'}, "delay_class[1].edges[0]: an edge is [from, to]"),
    ({"tail": '[[delay_class]]\nedges = [[2, 3], [1, 2]]\ndelay_s = "0.1"'},
     "delay_class[1].edges[1]: edge 1->2 already in delay_class[0]"),
    ({"tail": '[[delay_class]]\nedges = [[2, 3]]\ndelay_s = "0.1 +"'}, "delay_class[1].delay_s: bad expression '0.1 +'"),
    ({"tail": '[[obstacle]]\nid = 9\nposition = ["5"]\nradius = 1.0'}, "obstacle[0].position: needs 2 expressions, got 1"),
    ({"tail": '[[obstacle]]\nid = 9\nposition = ["5", "5"]\nradius = 0.0'}, "obstacle[0].radius: must be > 0, got 0.0"),
    ({"tail": '[[obstacle]]\nid = 9\nposition = ["5", "q"]\nradius = 1.0'},
     "obstacle[0].position[1]: bad expression 'q'"),
    ({"tail": '[[constraint]]\na = [0.0, 0.0]\nb = 1.0'}, "constraint[0].a: must be finite and not all zero"),
    ({"tail": '[[constraint]]\na = [0.0, nan]\nb = 1.0'}, "constraint[0].a: must be finite and not all zero"),
    ({"tail": '[[constraint]]\na = [1.0]\nb = 1.0'}, "constraint[0].a: needs 2 numbers, got 1"),
    ({"tail": '[[constraint]]\na = [1.0, 0.0]\nb = inf'}, "constraint[0].b: must be finite, got inf"),
    ({"tail": '[[leader]]\nid = 1\nposition = ["0", "0"]'}, "leader[1].id: duplicate agent id 1"),
    ({"tail": '[[leader]]\nid = 4\nposition = ["0"]'}, "leader[1].position: needs 2 expressions, got 1"),
    ({"tail": '[[follower]]\nid = 1\nq0 = [9.0, 9.0]'}, "follower[2].id: duplicate agent id 1"),
    ({"tail": '[[follower]]\nid = 7\nq0 = [9.0, 9.0, 1.0]'}, "follower[2].q0: needs 2 numbers, got 3"),
    ({"sub": ("true_params = [1.0, 0.0, 0.0]", "true_params = [1.0, 0.0]")},
     "model.true_params: pointmass needs 3 parameters, got 2"),
    ({"sub": ("nominal_params = [1.0, 0.0, 0.0]", "nominal_params = [1.0, 0.0, nan]")},
     "model.nominal_params[2]: must be finite, got nan"),
    ({"top": "leader = []", "sub": ("[[leader]]\nid = 1\nposition = [\"t\", \"0\"]", "")},
     "leader: at least one leader is required"),
]


@pytest.mark.parametrize("key", ["squeeze", "squeeze_obstacles", "pinch", "haven", "backup", "deadlock",
                                 "agent_radius", "speed_max"])
def test_a_key_of_a_removed_mechanism_is_refused_by_name(key: str) -> None:
    with pytest.raises(ScenarioError) as info:
        loads_scenario(small(safety=f"{key} = 1"), "x.toml")
    assert str(info.value).startswith(f"x.toml: safety.{key}: removed: "), str(info.value)


def test_the_ob_cbf_keys_of_safety_itself_load_as_the_obcbf_table() -> None:
    """Every key of [safety.obcbf] set in [safety] (an earlier file) gives the same scenario."""
    keys = 'k1 = 7.0\nmargins = "fixed"\nl_delta = 0.5\neps0 = 3.0\ninput_robust = true\n' \
        'speed_margins = false\nset_membership = false'
    flat = loads_scenario(small(safety=keys), "x.toml")
    table = loads_scenario(small(safety="[safety.obcbf]\n" + keys), "x.toml")
    assert flat == table
    ob = table.safety.obcbf
    assert (ob.k1, ob.margins, ob.l_delta, ob.eps0, ob.input_robust, ob.speed_margins, ob.set_membership) == \
        (7.0, "fixed", 0.5, 3.0, True, False, False)


@pytest.mark.parametrize(("parts", "reason"), EDGES_BAD)
def test_beyond_the_edge_of_each_rule_is_one_line_naming_the_key(parts: dict, reason: str) -> None:
    with pytest.raises(ScenarioError) as info:
        loads_scenario(small(**parts), "x.toml")
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith("x.toml: " + reason), msg


def test_load_scenario_names_the_file(tmp_path: Path) -> None:
    missing = tmp_path / "nope.toml"
    with pytest.raises(ScenarioError) as info:
        load_scenario(missing)
    assert str(info.value) == f"{missing}: cannot read: No such file or directory"
    bad = tmp_path / "bad.toml"
    bad.write_text(small(sub=("K = 1.0", "K = 0.0")))
    with pytest.raises(ScenarioError) as info:
        load_scenario(bad)
    assert str(info.value) == f"{bad}: control.K: must be > 0, got 0.0"
    good = tmp_path / "good.toml"
    good.write_text(small())
    assert load_scenario(str(good)).follower_ids == [2, 3]


def test_the_parameter_box_check_is_the_smallest_det_m_over_the_box() -> None:
    """Property 2 over the box: the loader accepts planar2 bounds iff det M(q, theta) > 0 for every
    corner theta and every q2 (det M, here from the matrix on a grid of q2, is smallest at
    cos^2 q2 = 1); boxes chosen so that the smallest det is at least 1e-3 away from 0."""
    import numpy as np

    from plant.models import Planar2

    arm, rng = Planar2(), np.random.default_rng(12)
    q2 = np.linspace(0.0, np.pi, 181)  # includes cos q2 = +-1
    seen = {True: 0, False: 0}
    while min(seen.values()) < 4:
        lo = np.array([rng.uniform(0.5, 1.5), rng.uniform(0.0, 0.6), rng.uniform(-0.1, 0.8)])
        hi = lo + rng.uniform(0.0, 0.3, size=3)
        corners = [np.array(c) for c in itertools.product(*zip(lo, hi))]
        dets = [np.linalg.det(arm.M(np.array([0.0, t]), th)) for th in corners for t in q2]
        # a3 <= 0 makes M22 = a3 not positive: no inertia, whatever the determinant says
        ok = min(dets) > 0 and lo[2] > 0
        if abs(min(dets)) < 1e-3:
            continue
        mid = (lo + hi) / 2
        params = ", ".join(repr(float(v)) for v in mid)
        bounds = ", ".join(f"[{float(a)!r}, {float(b)!r}]" for a, b in zip(lo, hi))
        text = small(model=f"param_bounds = [{bounds}]")
        text = text.replace('kind = "pointmass"', 'kind = "planar2"')
        text = text.replace("true_params = [1.0, 0.0, 0.0]", f"true_params = [{params}]")
        text = text.replace("nominal_params = [1.0, 0.0, 0.0]", f"nominal_params = [{params}]")
        try:
            loads_scenario(text, "x.toml")
            accepted = True
        except ScenarioError as exc:
            assert "not positive definite (Property 2)" in str(exc), str(exc)
            accepted = False
        assert accepted == ok, (lo, hi, min(dets))
        seen[ok] += 1


def test_a_negative_definite_inertia_box_is_refused() -> None:
    """a1, a3 < 0 with a2 = 0: det M = a1 a3 > 0, yet M is negative definite (M22 = a3 < 0)."""
    text = small(model="param_bounds = [[-1.2, -1.0], [0.0, 0.0], [-0.5, -0.4]]")
    text = text.replace('kind = "pointmass"', 'kind = "planar2"')
    text = text.replace("true_params = [1.0, 0.0, 0.0]", "true_params = [-1.1, 0.0, -0.45]")
    text = text.replace("nominal_params = [1.0, 0.0, 0.0]", "nominal_params = [-1.1, 0.0, -0.45]")
    with pytest.raises(ScenarioError, match=r"^x\.toml: model\.param_bounds: the box contains .* \(Property 2\)$"):
        loads_scenario(text, "x.toml")


def test_a_constraint_s_unit_form_is_the_same_half_plane_with_a_unit_normal() -> None:
    from hypothesis import given
    from hypothesis import strategies as st

    from wire.scenario import Constraint

    num = st.floats(-1e3, 1e3, allow_nan=False)

    @given(num, num, num, num, num)
    def check(a0: float, a1: float, b: float, x: float, y: float) -> None:
        if abs(a0) + abs(a1) < 1e-3:
            return
        u, bu = Constraint(a=[a0, a1], b=b).unit()
        n = (a0 * a0 + a1 * a1) ** 0.5  # an independent norm
        assert abs(u[0] * u[0] + u[1] * u[1] - 1.0) < 1e-12
        # the signed distance of (x, y) from the line, by the textbook formula
        assert abs((bu - u[0] * x - u[1] * y) - (b - a0 * x - a1 * y) / n) < 1e-9 * (1.0 + abs(b / n) + abs(x) + abs(y))

    check()


def test_the_filter_names_are_one_list() -> None:
    from agent.safety.filters import FILTERS as REGISTRY
    from corral.campaign_cli import FILTERS as CAMPAIGN
    from corral.report.load import FILTER_LABELS
    from wire.overrides import FILTERS as OVERRIDES
    from wire.scenario import FILTER_NAMES

    assert FILTER_NAMES[0] == "reference" and len(set(FILTER_NAMES)) == len(FILTER_NAMES) == 7
    # the reference filter is a controller of its own (agent.law.make); the registry holds the torque filters
    assert ["reference", *REGISTRY] == list(FILTER_NAMES) == list(FILTER_LABELS)
    assert CAMPAIGN is FILTER_NAMES and OVERRIDES is FILTER_NAMES
