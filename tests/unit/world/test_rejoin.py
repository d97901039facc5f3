"""A lost follower rejoins with a new incarnation; a stale incarnation is rejected (world and neighbours)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agent.law.controller import FollowerController
from agent.process.inbox import NeighbourInbox
from agent.setup import follower_specs
from netem.link import Impairments
from netem.topology import build_links
from runtime.conf import RunOptions
from runtime.memory import MemoryHub
from runtime.node import Node
from wire.codec import Codec, encode
from wire.messages import CmdMsg, Header, StateMsg
from wire.scenario import load_scenario
from wire.overrides import with_overrides
from world.loop import WorldLoop

PAPER = Path(__file__).resolve().parents[3] / "scenarios" / "paper.toml"


@pytest.fixture(scope="module")
def sc():
    return with_overrides(load_scenario(PAPER), filter="ob-cbf")


def cmd(fid: int, inc: int, seq: int, nb: int) -> bytes:
    return encode(CmdMsg(Header(f"agent-{fid}", inc, seq, 0.0), fid, [0.1, 0.2], "nominal", [1.0] * nb, 0, 0, 0))


def test_world_brakes_a_lost_follower_until_its_new_incarnation_commands(sc) -> None:
    hub = MemoryHub()
    node = Node("world", "t", hub.bus("world"))
    w = WorldLoop(node, sc, RunOptions(clock="realtime"), [], None)
    key, nb = node.keys.agent_cmd(3), len(w.names)
    w.k = 5
    w.handle("cmd", key, cmd(3, 100, 5, nb))
    w.sup.on_liveliness("corral/t/alive/agent-3", b"-", 7)
    w.k = 9
    assert w.sup.override(3, w.cmds[3], 9, exact=False) == "lost"
    w.handle("cmd", key, cmd(3, 100, 9, nb))  # the old process (its token gone) still talking: not a rejoin
    assert 3 in w.sup.dead
    w.handle("cmd", key, cmd(3, 200, 9, nb))  # the restarted process: a larger incarnation
    assert 3 not in w.sup.dead and w.sup.rejoins == 1
    assert w.sup.override(3, w.cmds[3], 9, exact=False) is None and w.cmds[3].hdr.incarnation == 200
    w.handle("cmd", key, cmd(3, 100, 50, nb))  # the stale one, however new its seq: rejected
    assert w.cmds[3].hdr.seq == 9 and node.codec.rejected["incarnation"] == 1
    assert [e[1] for e in w.sup.timeline] == ["lost", "rejoined"]


def test_neighbour_inbox_starts_over_for_a_new_incarnation_and_rejects_the_old(sc) -> None:
    links = [ln for _, ln in build_links(sc, Impairments()) if ln.dst == 1]
    src = links[0].src
    codec = Codec()
    inbox = NeighbourInbox(links, 0.02, 2, codec)
    state = lambda inc, seq: StateMsg(Header(f"agent-{src}", inc, seq, 0.0), src, [0.0, 0.0], [0.0, 0.0], [0.0, 0.0])
    assert inbox.take(state(10, 0)) and inbox.take(state(10, 1))
    assert inbox.line.watermark[src] == 1
    assert inbox.take(state(20, 500))  # a rejoin: lockstep's watermark starts over
    assert inbox.rejoined == 1 and inbox.line.watermark[src] == -1
    assert not inbox.take(state(10, 2)) and codec.rejected["incarnation"] == 1


def test_a_rejoining_controller_pairs_old_neighbour_samples_with_its_measured_state(sc) -> None:
    spec = follower_specs(sc, only=0)[0]
    ctrl = FollowerController(spec)
    q, dq = np.array([30.0, 40.0]), np.array([0.5, -0.25])
    ctrl.rejoin(q, dq)
    assert np.array_equal(ctrl.v_hat, dq)
    # every row of the own history, whatever tick a neighbour sample names, is the measured state
    assert np.array_equal(ctrl.hist[1234], np.concatenate([q, dq, dq]))
    assert np.array_equal(ctrl.theta_hat, spec.theta0)


def test_world_counts_commands_stamped_off_its_clock(sc) -> None:
    import time

    hub = MemoryHub()
    node = Node("world", "t", hub.bus("world"))
    w = WorldLoop(node, sc, RunOptions(clock="realtime"), [], None)
    nb = len(w.names)
    w.k = 500  # t = 10 s
    skewed = CmdMsg(Header("agent-2", 1, 500, time.time() - 2.0), 2, [0.1, 0.2], "nominal", [1.0] * nb, 0, 0, 0)
    fine = CmdMsg(Header("agent-2", 1, 501, time.time()), 2, [0.1, 0.2], "nominal", [1.0] * nb, 0, 0, 0)
    w.handle("cmd", node.keys.agent_cmd(2), encode(skewed))
    w.handle("cmd", node.keys.agent_cmd(2), encode(fine))
    assert dict(w.per_s["clock_skew"]) == {10: 1} and w.cmds[2].hdr.seq == 501  # counted, not dropped
