"""The codec: bit-exact round trips, and every malformed payload rejected and counted."""

from __future__ import annotations

import math
import struct

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wire.codec import MAX_PAYLOAD_BYTES, Codec, encode
from wire.keys import Keys, check_run_id
from wire.messages import CmdMsg, CtlMsg, Header, ReportMsg, StateMsg, TickMsg

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
vec = st.lists(finite, min_size=0, max_size=6)
headers = st.builds(Header, st.text(max_size=12), st.integers(0, 2**62), st.integers(-1, 2**40), finite)
states = st.builds(StateMsg, headers, st.integers(0, 1000), vec, vec, vec)
ticks = st.builds(TickMsg, headers, finite, st.lists(vec, max_size=4), st.lists(vec, max_size=4),
                  st.lists(vec, max_size=3), st.lists(vec, max_size=3), st.lists(vec, max_size=3))
cmds = st.builds(CmdMsg, headers, st.integers(0, 1000), vec, st.sampled_from(["qp", "nominal", "slack"]), vec,
                 st.integers(0, 2**40), st.integers(0, 2**40), st.integers(0, 100))


def _bits(values: list[float]) -> list[bytes]:
    return [struct.pack("<d", v) for v in values]


@settings(max_examples=150, deadline=None)
@given(st.one_of(states, ticks, cmds))
def test_round_trip_is_bit_exact(msg: StateMsg | TickMsg | CmdMsg) -> None:
    codec = Codec()
    out = codec.decode(encode(msg))
    assert out == msg
    assert type(out) is type(msg)
    if isinstance(msg, StateMsg):
        assert _bits(out.q) == _bits(msg.q) and _bits(out.v) == _bits(msg.v)  # -0.0, subnormals kept
    assert codec.total_rejected == 0


@settings(max_examples=60, deadline=None)
@given(states, st.sampled_from([math.nan, math.inf, -math.inf]), st.sampled_from(["q", "dq", "v"]))
def test_non_finite_rejected(msg: StateMsg, bad: float, field: str) -> None:
    bad_msg = msgspec.structs.replace(msg, **{field: [*getattr(msg, field), bad]})
    codec = Codec()
    assert codec.decode(encode(bad_msg)) is None
    assert codec.rejected["nonfinite"] == 1


def test_non_finite_in_tick_rows_and_header() -> None:
    codec = Codec()
    hdr = Header("world", 1, 0, 0.0)
    tick = TickMsg(hdr, 0.0, [[1.0, 2.0]], [[0.0, math.nan]], [], [], [])
    assert codec.decode(encode(tick)) is None
    assert codec.decode(encode(StateMsg(Header("a", 1, 0, math.inf), 1, [], [], []))) is None
    assert codec.rejected["nonfinite"] == 2


def test_wrong_schema_unknown_field_wrong_type_and_garbage() -> None:
    codec = Codec()
    good = msgspec.to_builtins(StateMsg(Header("a", 1, 0, 0.0), 1, [1.0], [1.0], [1.0]))
    assert codec.decode(msgspec.msgpack.encode({**good, "extra": 1})) is None  # unknown field
    assert codec.decode(msgspec.msgpack.encode({**good, "q": ["x"]})) is None  # wrong element type
    assert codec.decode(msgspec.msgpack.encode({**good, "kind": "nope"})) is None  # unknown tag
    assert codec.decode(msgspec.msgpack.encode({k: v for k, v in good.items() if k != "q"})) is None  # missing
    assert codec.decode(msgspec.msgpack.encode([1, 2, 3])) is None
    assert codec.rejected["schema"] == 5
    assert codec.decode(b"\xc1\xc1\xc1") is None  # never-used msgpack byte
    assert codec.decode(b"") is None
    assert codec.rejected["malformed"] == 2
    assert codec.decode(msgspec.msgpack.encode(good)) is not None
    assert codec.accepted == 1


def test_oversize_rejected_before_parsing() -> None:
    codec = Codec()
    assert codec.decode(b"\x00" * (10 * 1024 * 1024)) is None
    assert codec.rejected["oversize"] == 1
    big = StateMsg(Header("a", 1, 0, 0.0), 1, [0.5] * (MAX_PAYLOAD_BYTES // 9 + 10), [], [])
    assert codec.decode(encode(big)) is None
    assert codec.rejected["oversize"] == 2
    assert Codec(max_bytes=64 << 20).decode(encode(big)) == big


def test_kind_restriction_counts() -> None:
    codec = Codec()
    ctl = CtlMsg(Header("world", 1, 0, 0.0), "ping")
    assert codec.decode(encode(ctl), StateMsg) is None
    assert codec.decode(encode(ctl), (StateMsg, CtlMsg)) == ctl
    assert codec.rejected["kind"] == 1
    counts = codec.counts()
    assert counts["rejected_kind"] == 1 and counts["accepted"] == 1 and counts["rejected_schema"] == 0


def test_report_with_nested_body() -> None:
    codec = Codec()
    rep = ReportMsg(Header("world", 1, 5, 1.0), "world", "world", "ok", counters={"sent": 3}, stats={"x": 1.5},
                    body={"a": {"b": [1.0, None, "s"]}})
    assert codec.decode(encode(rep)) == rep
    bad = msgspec.structs.replace(rep, body={"a": [math.nan]})
    assert codec.decode(encode(bad)) is None


def test_keys() -> None:
    k = Keys("run-1")
    assert k.agent_state(3) == "corral/run-1/agent/3/state"
    assert k.state_of(11, {11}) == "corral/run-1/leader/11/state"
    assert k.tick == "corral/run-1/world/tick"
    assert Keys.last_chunk(k.alive("agent-3")) == "agent-3"
    for bad in ("", "a/b", "a*", "x" * 65):
        with pytest.raises(ValueError):
            check_run_id(bad)


def test_the_first_rejection_of_each_reason_is_logged_once_naming_reason_and_key(caplog) -> None:
    import logging

    from wire.codec import header

    c = Codec()
    with caplog.at_level(logging.WARNING, logger="wire.codec"):
        c.reject("shape", "corral/r/agent/1/state")
        c.reject("shape", "corral/r/agent/2/state")  # counted, not logged again
        c.reject("sender")
    msgs = [r.getMessage() for r in caplog.records]
    assert msgs == ["rejected a message (shape) on corral/r/agent/1/state; further ones are only counted",
                    "rejected a message (sender) on ?; further ones are only counted"]
    assert c.rejected == {"shape": 2, "sender": 1} and c.total_rejected == 3
    assert header("agent-3", 9, 42, 1.5) == Header("agent-3", 9, 42, 1.5)


def test_every_rejection_names_its_key_and_the_limit_is_inclusive(caplog) -> None:
    import logging

    good = encode(StateMsg(Header("agent-1", 1, 1, 0.0), 1, [1.0, 2.0], [0.0, 0.0], [0.0, 0.0]))
    cases = {
        "oversize": (Codec(max_bytes=len(good) - 1), good, None),
        "malformed": (Codec(), b"\xc1", None),
        "schema": (Codec(), msgspec.msgpack.encode({"kind": "state"}), None),
        "kind": (Codec(), good, TickMsg),
        "nonfinite": (Codec(), encode(CmdMsg(Header("agent-1", 1, 1, 0.0), 1, [1.0, 2.0], "qp", [math.nan], 0, 0, 0)), None),
    }
    for reason, (c, data, expect) in cases.items():
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="wire.codec"):
            assert c.decode(data, expect, f"corral/r/{reason}") is None
        assert c.rejected == {reason: 1}
        assert [r.getMessage() for r in caplog.records] == [
            f"rejected a message ({reason}) on corral/r/{reason}; further ones are only counted"]
    c = Codec(max_bytes=len(good))  # a payload of exactly the limit is not above it
    assert c.decode(good) is not None and c.decode(good) is not None and c.accepted == 2
    nan_stats = encode(ReportMsg(Header("agent-1", 1, 1, 0.0), "agent-1", "agent", "ok", stats={"x": math.nan}))
    c = Codec()
    assert c.decode(nan_stats) is None and c.rejected == {"nonfinite": 1}


def test_on_reject_is_called_with_each_reason_and_decode_without_a_key_logs_it_unknown(caplog) -> None:
    """``on_reject`` gets the reason of every rejection (decode's and the node's own); a decode
    given no key logs it as ``?``, as :meth:`Codec.reject` does."""
    import logging

    c, seen = Codec(), []
    c.on_reject = seen.append
    with caplog.at_level(logging.WARNING, logger="wire.codec"):
        assert c.decode(b"\xc1") is None
        assert c.decode(b"\xc1") is None
        c.reject("shape", "corral/r/agent/1/state")
        assert c.decode(encode(CtlMsg(Header("world", 1, 0, 0.0), "ping")), StateMsg) is None
    assert seen == ["malformed", "malformed", "shape", "kind"]
    assert [r.getMessage() for r in caplog.records] == [
        "rejected a message (malformed) on ?; further ones are only counted",
        "rejected a message (shape) on corral/r/agent/1/state; further ones are only counted",
        "rejected a message (kind) on ?; further ones are only counted"]


_any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)
#: near the overflow threshold a finite list's sum is infinite: the case the fast check must not reject
_huge = st.sampled_from([1.7e308, -1.7e308, 1e308, 5e307, math.inf, -math.inf, math.nan, 0.0, -0.0, 5e-324])


@settings(max_examples=400, deadline=None)
@given(st.lists(st.lists(st.one_of(_any_float, _huge), max_size=4), max_size=6))
def test_the_fast_finite_checks_agree_with_the_check_per_value(rows) -> None:
    from wire.codec import _flat_ok, _flat_ok_ref, _rows_ok, _rows_ok_ref

    assert _rows_ok(rows) == _rows_ok_ref(rows) == all(math.isfinite(x) for r in rows for x in r)
    flat = [x for r in rows for x in r]
    assert _flat_ok(flat) == _flat_ok_ref(flat)


def test_a_finite_tick_whose_sum_overflows_is_accepted_and_one_nan_among_many_is_not() -> None:
    big = [[1.7e308, 1.7e308]] * 3  # every value finite, their sum is not
    tick = TickMsg(Header("world", 1, 0, 1.0), 0.0, big, big, [], [], [])
    assert Codec().decode(encode(tick), TickMsg) is not None
    rows = [[0.1, 0.2]] * 14
    bad = [list(r) for r in rows]
    bad[9][1] = math.nan
    codec = Codec()
    assert codec.decode(encode(TickMsg(Header("world", 1, 0, 1.0), 0.0, rows, bad, [], [], [])), TickMsg) is None
    assert codec.rejected["nonfinite"] == 1
