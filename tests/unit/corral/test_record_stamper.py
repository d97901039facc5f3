"""The bus recorder's per-payload work (``WireStamper``): bytes unchanged, times from the header only."""

from __future__ import annotations

import math

import msgspec
from hypothesis import given
from hypothesis import strategies as st

from corral.record.bus_recorder import WirePeek, WireStamper
from wire.codec import Codec, encode, header
from wire.messages import CmdMsg, CtlMsg, ReportMsg, StateMsg, TickMsg

DT = 0.02
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


def cmd(seq: int, t_send: float = 1.8e9, agent: int = 3) -> CmdMsg:
    return CmdMsg(hdr=header(f"agent-{agent}", 7, seq, t_send), agent_id=agent, tau=[1.0, -2.0], mode="qp",
                  s=[0.5] * 8, step_ns=100, qp_ns=50, stale=0, theta_hat=[1.0, 0.1, 0.5])


@given(seq=st.integers(0, 10**7), t_send=st.floats(0, 4e9), q=st.lists(finite, min_size=2, max_size=2))
def test_bytes_pass_unchanged_with_times_from_the_header(seq: int, t_send: float, q: list[float]) -> None:
    s = WireStamper("r", DT)
    key = "corral/r/agent/4/state"
    data = encode(StateMsg(hdr=header("agent-4", 1, seq, t_send), agent_id=4, q=q, dq=[0.0, 0.0], v=[0.0, 0.0]))
    [(k, out, log_ns, pub_ns)] = s.stamp(key, s.route(key), data)
    assert k == key and out is data  # not a copy, not a re-encoding
    assert log_ns == round(seq * DT * 1e9) and pub_ns == int(t_send * 1e9)
    # the header peek agrees with the full decode
    full = Codec().decode(data, StateMsg)
    assert msgspec.msgpack.decode(data, type=WirePeek).hdr == full.hdr


@given(t_s=st.floats(0, 1e6), seq=st.integers(0, 10**6))
def test_a_tick_is_logged_at_its_simulation_time(t_s: float, seq: int) -> None:
    s = WireStamper("r", DT)
    key = "corral/r/world/tick"
    data = encode(TickMsg(hdr=header("world", 1, seq, 1.0), t_s=t_s, q=[[1.0, 2.0]], dq=[[0.0, 0.0]], ob_p=[], ob_v=[],
                          ob_a=[]))
    [(_k, _d, log_ns, _p)] = s.stamp(key, s.route(key), data)
    assert log_ns == round(t_s * 1e9)


def test_rejections_other_kinds_and_stop() -> None:
    s = WireStamper("r", DT)
    key = "corral/r/agent/3/cmd"
    route = s.route(key)
    assert s.stamp(key, route, b"\xc1") == []  # 0xc1 is never valid msgpack
    assert s.stamp(key, route, msgspec.msgpack.encode({"kind": "cmd", "hdr": "nope"})) == []
    assert s.stamp(key, route, encode(cmd(1, t_send=math.inf))) == []
    probe = encode(CtlMsg(hdr=header("agent-3", 7, -1, 1.0), what="probe"))
    assert s.stamp(key, route, probe) == []  # a probe on a command key is not part of the record
    assert len(s.stamp(key, route, encode(cmd(2)))) == 1
    counts = s.codec.counts()
    assert (counts["rejected_malformed"], counts["rejected_schema"], counts["rejected_nonfinite"]) == (1, 1, 1)
    assert counts["accepted"] == 1 and s.other_kind == 1
    assert s.route("corral/r/alive/world") is None
    ctl = "corral/r/ctl/world"
    assert not s.stop_seen.is_set()
    s.stamp(ctl, s.route(ctl), encode(CtlMsg(hdr=header("world", 1, 9, 1.0), what="progress", value=9)))
    assert not s.stop_seen.is_set()
    [(_k, _d, log_ns, _p)] = s.stamp(ctl, s.route(ctl), encode(CtlMsg(hdr=header("world", 1, 9, 1.0), what="stop")))
    assert s.stop_seen.is_set() and log_ns == round(9 * DT * 1e9)
    report = encode(ReportMsg(hdr=header("agent-3", 7, 100, 1.0), proc="agent-3", role="agent", status="ok",
                              delays=[[1.0, 2.0, 3.0, 4.0, 5.0]] * 40_000))  # above the node's 1 MB limit
    assert len(report) > 1 << 20
    rk = "corral/r/report/agent-3"
    assert s.stamp(rk, s.route(rk), report)[0][1] is report


def test_decimation_first_matching_rule_and_counts() -> None:
    s = WireStamper("r", DT, [("agent/*/cmd", 4), ("agent/**", 3), ("world/tick", 2)])
    assert s.route("corral/r/agent/1/cmd")[2:] == (4, "agent/*/cmd=4")
    assert s.route("corral/r/agent/1/state")[2:] == (3, "agent/**=3")
    assert s.route("corral/r/leader/11/state")[2:] == (1, "")
    key = "corral/r/agent/1/cmd"
    kept = [k for k in range(20) if s.stamp(key, s.route(key), encode(cmd(k, agent=1)))]
    assert kept == [0, 4, 8, 12, 16]
    assert s.decimated == {"agent/*/cmd=4": 15, "agent/**=3": 0, "world/tick=2": 0}
    meta = s.metadata()
    assert meta["decimate"] == "agent/*/cmd=4,agent/**=3,world/tick=2"
    assert meta["decimated[agent/*/cmd=4]"] == "15" and meta["accepted"] == "20"
