"""Bad input at the loader and the codec (issue 10): every case is a one-line error naming the
file and the key (exit 2 from the CLI), or a counted rejection -- never a traceback or a hang.

* expression strings (the whitelist language, ``wire.expr``), generated from its own tokens
  and from arbitrary text, parsed and evaluated, alone and inside a scenario;
* TOML mutations of every key of a scenario (each leaf and each table: wrong type, non-finite,
  negative, zero, huge, empty, deleted, an unknown key beside it), loaded in-process, and a
  sample of them through ``corral check`` / ``corral run`` as subprocesses;
* random bytes, random msgpack and damaged real messages at ``Codec.decode`` for every kind
  a node expects on its keys.

The bus side (a node's inbound path and a whole run with garbage on every key) is in
``tests/unit/world/test_bus_garbage.py``.
"""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
import tomllib
from datetime import timedelta
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from wire.codec import REJECT_REASONS, Codec, encode
from wire.expr import Expr, ExprError
from wire.messages import CmdMsg, CtlMsg, Header, ReportMsg, StateMsg, TickMsg
from wire.scenario import Scenario, ScenarioError, loads_scenario

CROSSING = Path(__file__).resolve().parents[2] / "data" / "crossing.toml"
#: the crossing scenario shortened: a load is ~1 ms, so every key and mutation fits in the default suite
BASE_TEXT = CROSSING.read_text().replace("duration_s = 20.0", "duration_s = 2.0")
BASE: dict = tomllib.loads(BASE_TEXT)

FAST = settings(max_examples=150, deadline=timedelta(seconds=5), derandomize=True,
                suppress_health_check=[HealthCheck.too_slow])


def assert_one_line(exc: Exception, source: str) -> None:
    msg = str(exc)
    assert "\n" not in msg and "\r" not in msg, msg
    assert msg.startswith(f"{source}: "), msg


# -- a TOML writer for the mutated tables (tomllib only reads) ---------------------------------

def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string (json escapes are a subset of TOML's)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def to_toml(doc: dict) -> str:
    """TOML text of ``doc``: top-level scalars, then tables, then arrays of tables."""
    out = [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in doc.items()
           if not isinstance(v, dict) and not (isinstance(v, list) and v and all(isinstance(x, dict) for x in v))]
    for k, v in doc.items():
        if isinstance(v, dict):
            out.append(f"[{json.dumps(k)}]")
            out += [f"{json.dumps(a)} = {_toml_value(b)}" for a, b in v.items()]
    for k, v in doc.items():
        if isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for item in v:
                out.append(f"[[{json.dumps(k)}]]")
                out += [f"{json.dumps(a)} = {_toml_value(b)}" for a, b in item.items()]
    return "\n".join(out) + "\n"


def test_the_writer_round_trips_the_scenario() -> None:
    """The writer is what the mutations go through: unmutated, it must give back the same scenario."""
    assert tomllib.loads(to_toml(BASE)) == BASE
    assert loads_scenario(to_toml(BASE), "w.toml") == loads_scenario(BASE_TEXT, "w.toml")


# -- every key of the scenario ---------------------------------------------------------------------

Path_ = tuple[Any, ...]


def leaf_paths(node: Any, prefix: Path_ = ()) -> list[Path_]:
    """Every key path of ``node``: tables, their keys, and each element of an array."""
    out: list[Path_] = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += leaf_paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += leaf_paths(v, (*prefix, i))
    return out


PATHS = leaf_paths(BASE)
DELETE = object()
#: what each key is replaced with: every other type, non-finite, out-of-range, empty, nested
REPLACEMENTS: list[Any] = ["x", "sqrt(t-1)", True, -1, 0.0, -1.0, 1e308, math.nan, -math.inf, [], [[1.0, 2.0]],
                           {"bogus": 1}, 2**63, DELETE]


def mutated(path: Path_, value: Any) -> dict:
    doc = copy.deepcopy(BASE)
    parent = doc
    for key in path[:-1]:
        parent = parent[key]
    last = path[-1]
    if value is DELETE:
        del parent[last]
    else:
        parent[last] = value
    return doc


def _at(doc: Any, path: Path_) -> Any:
    for key in path:
        doc = doc[key]
    return doc


def load_or_fail(doc: dict, source: str = "bad.toml") -> Scenario | None:
    """The scenario, or None after checking the error is the one-line ScenarioError."""
    try:
        return loads_scenario(to_toml(doc), source)
    except ScenarioError as exc:
        assert_one_line(exc, source)
        return None


def test_every_key_mutated_is_a_one_line_error_or_a_scenario() -> None:
    """Each key path x each replacement (about 1000 loads): a Scenario or a one-line ScenarioError,
    nothing else.  A wrong type or a non-finite number is refused on every numeric key."""
    accepted: list[tuple[Path_, Any]] = []
    for path in PATHS:
        for value in REPLACEMENTS:
            if load_or_fail(mutated(path, value)) is not None:
                accepted.append((path, value))
    # NaN, infinity, a boolean or a table in place of a value is accepted nowhere (an empty table
    # in place of a table is: every key of [safety] has a default)
    for path, value in accepted:
        original = _at(BASE, path)
        assert not (isinstance(value, float) and not math.isfinite(value)), (path, value)
        assert not isinstance(value, bool), (path, value)
        assert not isinstance(value, dict) or isinstance(original, dict), (path, value)
    assert len(accepted) < 0.2 * len(PATHS) * len(REPLACEMENTS), len(accepted)
    # and the unknown key beside every table's keys
    for path in PATHS:
        parent = BASE
        for key in path[:-1]:
            parent = parent[key]
        if isinstance(parent, dict):
            doc = mutated((*path[:-1], "bogus_key"), 1.0)
            assert load_or_fail(doc) is None, path


JSONISH = st.recursive(
    st.none() | st.booleans() | st.integers(-2**63, 2**63 - 1) | st.floats() | st.text(max_size=12),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=8,
)


@FAST
@given(path=st.sampled_from(PATHS), value=JSONISH)
def test_random_values_at_random_keys(path: Path_, value: Any) -> None:
    doc = mutated(path, value)
    try:
        text = to_toml(doc)
    except TypeError:  # None has no TOML spelling: the key is deleted instead
        text = to_toml(mutated(path, DELETE))
    try:
        loads_scenario(text, "h.toml")
    except ScenarioError as exc:
        assert_one_line(exc, "h.toml")


@FAST
@given(data=st.binary(max_size=300) | st.text(max_size=300).map(str.encode))
def test_random_files_are_one_line_errors(data: bytes) -> None:
    try:
        loads_scenario(data, "r.toml")
    except ScenarioError as exc:
        assert_one_line(exc, "r.toml")
    else:
        raise AssertionError("random bytes made a scenario")


# -- expression strings ----------------------------------------------------------------------------

TOKENS = ["t", "pi", "1", "2.5", ".5", "0", "1e308", "1e-320", "9" * 30, "+", "-", "*", "/", "**", "(", ")", ",",
          "sin", "cos", "exp", "sqrt", "abs", "min", "max", " ", "x", "e", "1e", "nan", "inf", "__import__", "t.",
          ";", "[", "'", "\\", "\n", "\x00", "é", "lambda", "os"]
EXPRS = st.lists(st.sampled_from(TOKENS), max_size=30).map("".join) | st.text(max_size=40)
TS = [0.0, 0.5, 1.0, 7.25, 900.0]


@FAST
@given(text=EXPRS)
def test_generated_expressions_parse_or_fail_cleanly(text: str) -> None:
    """Parse: an Expr or ExprError.  Evaluate (value, jet) at a few times: a float or ExprError;
    the vectorised jets: an array of the right shape (non-finite allowed, the loader checks it)."""
    try:
        e = Expr(text)
    except ExprError as exc:
        assert "\n" not in str(exc)
        return
    for t in TS:
        for f in (e, e.jet):
            try:
                out = f(t)
            except ExprError as exc:
                assert "\n" not in str(exc)
            else:
                assert all(type(v) is float for v in (out if isinstance(out, tuple) else (out,))), (text, out)
    jets = e.jet_array(np.array(TS))
    assert jets.shape == (3, len(TS)) and jets.dtype == np.float64


@pytest.mark.parametrize("text", [
    "(" * 150 + "t" + ")" * 150,  # deeper than the parser's recursion allows
    "-" * 1500 + "t",
    "t" + "+t" * 999,  # a flat chain is a deep tree: the compilers recurse per operator
    "2**" * 600 + "2",
    "sin(" * 300 + "t" + ")" * 300,
])
def test_deep_expressions_are_errors_not_recursion(text: str) -> None:
    """These are errors, not a RecursionError (a traceback from `corral run`), all within the 2000
    characters the language allows."""
    with pytest.raises(ExprError, match="nested deeper than"):
        Expr(text)


@pytest.mark.parametrize("text, why", [
    ("sqrt(t-5)", "math domain error"),  # would raise ValueError out of Expr.__call__ / jet
    ("(t-3)**0.5", "not a real number"),  # would return a complex number, and TypeError from jet
])
def test_values_that_are_not_real_numbers_are_expr_errors(text: str, why: str) -> None:
    e = Expr(text)
    for f in (e, e.jet):
        with pytest.raises(ExprError, match=why):
            f(1.0)
    assert e(9.0 if text.startswith("sqrt") else 7.0) == 2.0  # where it is real, it is the value


@FAST
@given(text=EXPRS, where=st.sampled_from(["leader", "obstacle", "delay"]))
def test_generated_expressions_in_a_scenario(text: str, where: str) -> None:
    doc = copy.deepcopy(BASE)
    if where == "leader":
        doc["leader"][0]["position"][0] = text
    elif where == "obstacle":
        doc["obstacle"][0]["position"][1] = text
    else:
        doc["delay_class"][1]["delay_s"] = text
    load_or_fail(doc, "e.toml")


# -- through the command line: exit 2, one line on stderr, no traceback ---------------------------

CLI_CASES = [
    ("check", ("delay_class", 1, "delay_s"), "sqrt(t-5)"),  # a traceback before the fix (ValueError)
    ("check", ("leader", 0, "position", 0), "t" + "+t" * 999),  # RecursionError before the fix
    ("run", ("control", "tau_max"), math.nan),
    ("run", ("model", "param_bounds", 1), {"lo": 0.0}),
]


@pytest.mark.parametrize("cmd, path, value", CLI_CASES, ids=[f"{c}-{'.'.join(map(str, p))}" for c, p, _ in CLI_CASES])
def test_cli_bad_input_is_exit_2_and_one_line(tmp_path: Path, cmd: str, path: Path_, value: Any) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(to_toml(mutated(path, value)))
    args = [sys.executable, "-m", "corral.cli", cmd, str(bad)]
    if cmd == "run":
        args += ["--out", str(tmp_path / "run"), "--transport", "inproc"]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and f"{bad}: " in lines[0], proc.stderr  # "corral: FILE: key: reason" from run


# -- the codec ------------------------------------------------------------------------------------

HDR = Header("agent-1", 7, 3, 12.5)
REAL = [
    encode(StateMsg(HDR, 1, [1.0, 2.0], [0.0, 0.5], [0.1, 0.2])),
    encode(TickMsg(Header("world", 1, 3, 1.0), 0.03, [[1.0, 2.0]], [[0.0, 0.0]], [[8.0, 0.0]], [[0.0, 0.0]], [[0.0, 0.0]])),
    encode(CmdMsg(HDR, 1, [3.0, -4.0], "qp", [1.0, 2.0], 10, 5, 0)),
    encode(CtlMsg(Header("world", 1, 0, 1.0), "start", "", 2.0)),
    encode(ReportMsg(HDR, "agent-1", "agent", "ok", stats={"a": 1.0})),
]
#: what each receiving loop asks the codec for on its keys (agent.process.loop, world.loop, world.leaders)
EXPECTS: list[type | tuple[type, ...] | None] = [(StateMsg, CtlMsg), (TickMsg, CtlMsg), (CmdMsg, CtlMsg), CtlMsg,
                                                 ReportMsg, None]


def decode_counted(codec: Codec, data: bytes, expect: Any) -> object:
    """Decode; exactly one of: an accepted message, or one rejection with a known reason."""
    before_acc, before_rej = codec.accepted, dict(codec.rejected)
    msg = codec.decode(data, expect, "k")
    new = {r: n - before_rej.get(r, 0) for r, n in codec.rejected.items() if n != before_rej.get(r, 0)}
    if msg is None:
        assert codec.accepted == before_acc and sum(new.values()) == 1 and set(new) <= set(REJECT_REASONS), new
    else:
        assert codec.accepted == before_acc + 1 and not new
        assert expect is None or isinstance(msg, expect)
    return msg


@FAST
@given(data=st.binary(max_size=200), expect=st.sampled_from(EXPECTS))
def test_random_bytes_are_counted_rejections(data: bytes, expect: Any) -> None:
    assert decode_counted(Codec(max_bytes=150), data, expect) is None or len(data) <= 150


@FAST
@given(obj=JSONISH, expect=st.sampled_from(EXPECTS))
def test_random_msgpack_is_a_counted_rejection(obj: Any, expect: Any) -> None:
    """Well-formed msgpack that is not a message (or of the wrong kind): schema/kind, counted."""
    decode_counted(Codec(), msgspec.msgpack.encode(obj), expect)


@FAST
@given(i=st.integers(0, len(REAL) - 1), cut=st.integers(0, 400), flips=st.lists(st.tuples(st.integers(0, 400),
                                                                                          st.integers(1, 255)), max_size=3),
       expect=st.sampled_from(EXPECTS))
def test_damaged_real_messages(i: int, cut: int, flips: list[tuple[int, int]], expect: Any) -> None:
    """Truncated and byte-flipped real messages: a message (with finite floats) or one counted rejection."""
    data = bytearray(REAL[i][: max(cut, 1)])
    for pos, x in flips:
        data[pos % len(data)] ^= x
    msg = decode_counted(Codec(), bytes(data), expect)
    if msg is not None:
        floats = [v for v in _walk(msgspec.to_builtins(msg)) if isinstance(v, float)]
        assert all(math.isfinite(v) for v in floats), msg


def _walk(x: Any):  # noqa: ANN202
    if isinstance(x, dict):
        for v in x.values():
            yield from _walk(v)
    elif isinstance(x, list):
        for v in x:
            yield from _walk(v)
    else:
        yield x


@pytest.mark.parametrize("path", [("control", "K"), ("model", "nominal_noise")])
def test_the_largest_accepted_numbers_pass_corral_check(path: Path_) -> None:
    """1e308 at these keys loaded and then overflowed inside `corral check` (the margins cube a
    speed; numpy refuses a uniform draw over 2e308): the loader now stops at 1e12, which works."""
    from agent.safety.checks import check_scenario
    from wire.scenario import MAX_MAGNITUDE

    assert load_or_fail(mutated(path, 1e308)) is None
    sc = load_or_fail(mutated(path, MAX_MAGNITUDE))
    assert sc is not None
    check_scenario(sc)
