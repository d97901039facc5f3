"""The secure bus (mutual TLS + the router's access control) on 127.0.0.1, in the pattern of Zenoh's own
``authentication.rs``/``acl.rs``: a router with the run's config, clients holding one certificate each.

* a session without a certificate (or with one from another CA, or over plain TCP) cannot connect;
* a client holding follower 5's certificate that puts forged commands on follower 3's command key is
  denied by the router and the world's plant is unaffected; the positive control (the same puts, the same
  TLS, access control off) shows that they arrive and move the plant;
* a forged payload on follower 5's *own* key (header and agent id of follower 3; an ``abort`` signed
  "launcher" on its own ctl key) passes the router and is rejected by the world (``sender``): what Zenoh's
  ACL cannot express;
* the router process counts the messages its ACL denied;
* the secure lockstep run has the in-process digest (and, slow, the plain Zenoh run's).

Every wait is bounded.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Iterator

import numpy as np
import pytest
import zenoh

from corral.pki import ensure_pki, run_names
from runtime.acl import acl_config
from runtime.bus import BusConf, ZenohBus, free_port, open_session, tls_conf
from runtime.conf import RunOptions
from runtime.node import Node
from runtime.router import router_conf
from wire.codec import encode
from wire.derived import barrier_names
from wire.messages import CmdMsg, Header
from wire.overrides import with_overrides
from wire.scenario import load_scenario
from world.core import World
from world.loop import WorldLoop

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "scenarios" / "paper.toml"
CROSSING = ROOT / "tests" / "data" / "crossing.toml"
RUN = "sec1"
WAIT_S = 10.0


@pytest.fixture(scope="module")
def sc():
    return with_overrides(load_scenario(PAPER), duration_s=1.0)


@pytest.fixture(scope="module")
def pki(sc, tmp_path_factory: pytest.TempPathFactory):
    return ensure_pki(tmp_path_factory.mktemp("pki"), run_names(sc.follower_ids) + ["intruder"])


def _client(endpoint: str, pki_dir: Path | None, name: str) -> zenoh.Session:
    tls = tls_conf(str(pki_dir), name) if pki_dir is not None else None
    conf = BusConf(mode="client", listen=(), connect=(endpoint,), tls=tls)
    from runtime.bus import make_config

    cfg = make_config(conf)
    cfg.insert_json5("connect/timeout_ms", "500")  # fail within 0.5 s rather than retry for ever
    cfg.insert_json5("connect/exit_on_failure", "true")
    return zenoh.open(cfg)


@pytest.fixture
def secure_router(sc, pki) -> Iterator[Callable[[bool], str]]:
    """Start an in-process router with mutual TLS, with (True) or without (False) the run's access control."""
    sessions = []

    def start(acl: bool) -> str:
        ep = f"tls/127.0.0.1:{free_port()}"
        conf = router_conf((ep,), pki=str(pki.dir), acl=acl_config(sc, RUN) if acl else None)
        sessions.append(open_session(conf))
        return ep

    yield start
    for s in sessions:
        s.close()


def test_no_certificate_no_session(secure_router, pki, tmp_path: Path) -> None:
    ep = secure_router(True)
    with pytest.raises(zenoh.ZError):  # TLS without a client certificate: the router demands one (mTLS)
        cfg = zenoh.Config()
        cfg.insert_json5("mode", '"client"')
        cfg.insert_json5("connect/endpoints", json.dumps([ep]))
        cfg.insert_json5("connect/timeout_ms", "500")
        cfg.insert_json5("transport/link/tls", json.dumps({"root_ca_certificate": str(pki.ca)}))
        zenoh.open(cfg).close()
    with pytest.raises(zenoh.ZError):  # plain TCP to the TLS port
        _client(ep.replace("tls/", "tcp/"), None, "").close()
    other = ensure_pki(tmp_path / "other", ["agent-3"])  # a valid certificate, but from another CA
    with pytest.raises(zenoh.ZError):
        _client(ep, other.dir, "agent-3").close()
    _client(ep, pki.dir, "agent-3").close()  # the positive control: the run's own certificate connects


@pytest.mark.timeout(60)
def test_a_certificate_unknown_to_the_acl_hears_nothing(secure_router, pki) -> None:
    """The intruder's certificate is signed by the run's CA but names no process: it connects, and its
    subscription to the whole run stays silent while the recorder's (the positive control) hears the ticks."""
    ep = secure_router(True)
    world, rec, intruder = (_client(ep, pki.dir, n) for n in ("world", "recorder", "intruder"))
    try:
        heard: dict[str, list[str]] = {"recorder": [], "intruder": []}
        rec.declare_subscriber(f"corral/{RUN}/**", lambda s: heard["recorder"].append(str(s.key_expr)))
        intruder.declare_subscriber(f"corral/{RUN}/**", lambda s: heard["intruder"].append(str(s.key_expr)))
        pub = world.declare_publisher(f"corral/{RUN}/world/tick")
        deadline = time.monotonic() + WAIT_S
        while len(heard["recorder"]) < 20:
            assert time.monotonic() < deadline, "the recorder never heard the ticks"
            pub.put(b"tick")
            time.sleep(0.01)
        time.sleep(0.2)
        assert heard["intruder"] == []
    finally:
        for s in (world, rec, intruder):
            s.close()


def _forge(tau: list[float], agent_id: int, sender: str, seq: int, n_barriers: int) -> bytes:
    return encode(CmdMsg(Header(sender, 1, seq, time.time()), agent_id, tau, "nominal", [1.0] * n_barriers, 0, 0, 0))


def _attack(sc, ep: str, pki, acl_on: bool, key_id: int, body_id: int) -> WorldLoop:
    """The world (its certificate) and an attacker holding agent-5's; the attacker puts 200 forged commands
    ``tau = [60, 60]`` for follower ``body_id`` (header agent-``body_id``) on agent/``key_id``/cmd, between two
    genuine commands of its own (seq 0, then seq 1) that mark the start and the end of the attack."""
    world_bus = ZenohBus(_client(ep, pki.dir, "world"))
    attacker = _client(ep, pki.dir, "agent-5")
    node = Node("world", RUN, world_bus)
    loop = WorldLoop(node, sc, RunOptions(), expect=[], out=None)
    nb = len(loop.names)
    own = attacker.declare_publisher(f"corral/{RUN}/agent/5/cmd")
    target = attacker.declare_publisher(f"corral/{RUN}/agent/{key_id}/cmd")
    deadline = time.monotonic() + WAIT_S
    while 5 not in loop.cmds:  # routing settled: agent-5's own command reaches the world
        assert time.monotonic() < deadline, "the world never heard agent-5's own command"
        own.put(_forge([0.0, 0.0], 5, "agent-5", 0, nb))
        loop.drain(0.05)
    for _ in range(200):
        target.put(_forge([60.0, 60.0], body_id, f"agent-{body_id}", 0, nb))
    own.put(_forge([0.0, 0.0], 5, "agent-5", 1, nb))  # same session, same key space: ordered after the attack
    while loop.cmds[5].hdr.seq < 1:
        assert time.monotonic() < deadline, "the end marker never arrived"
        loop.drain(0.05)
    loop.drain(0.2)  # anything still queued
    attacker.close()
    return loop


def _plant_after_one_tick(loop: WorldLoop) -> tuple[np.ndarray, np.ndarray]:
    lp, ob = loop.publish_tick(0)
    loop.close_tick(0, lp, ob, exact=True)
    return loop.world.q.copy(), loop.world.dq.copy()


def _reference(sc, loop: WorldLoop) -> tuple[np.ndarray, np.ndarray]:
    """One tick of the true plants with agent-5's genuine zero torque and every other follower braked
    (what the world does without a command in lockstep), computed apart from the loop."""
    ref = World(sc)
    taus = np.array([np.zeros(sc.dof) if fid == 5 else loop.sup.brake(ref.q[i], ref.dq[i])
                     for i, fid in enumerate(sc.follower_ids)])
    ref.advance(taus)
    return ref.q, ref.dq


@pytest.mark.timeout(60)
@pytest.mark.parametrize("acl_on", [True, False], ids=["acl", "control-no-acl"])
def test_forged_commands_on_follower_3_key(sc, pki, secure_router, acl_on: bool) -> None:
    ep = secure_router(acl_on)
    loop = _attack(sc, ep, pki, acl_on, key_id=3, body_id=3)
    try:
        i3 = sc.follower_ids.index(3)
        q_ref, dq_ref = _reference(sc, loop)
        q, dq = _plant_after_one_tick(loop)
        if acl_on:
            assert 3 not in loop.cmds  # the router dropped every forged command
            assert np.array_equal(q, q_ref) and np.array_equal(dq, dq_ref)
        else:  # positive control: without the ACL the forgery arrives and drives follower 3's plant
            assert loop.cmds[3].tau == [60.0, 60.0]
            assert not np.allclose(dq[i3], dq_ref[i3])
            others = [i for i in range(len(sc.follower_ids)) if i != i3]
            assert np.array_equal(dq[others], dq_ref[others])
        assert loop.node.codec.rejected["sender"] == 0
    finally:
        loop.node.close()
        loop.node.bus.close()


@pytest.mark.timeout(60)
def test_forged_payload_on_own_key_is_rejected_by_the_world(sc, pki, secure_router) -> None:
    """agent-5 may put on agent/5/cmd; a payload there claiming to be follower 3 is the world's to refuse."""
    ep = secure_router(True)
    loop = _attack(sc, ep, pki, True, key_id=5, body_id=3)
    try:
        assert 3 not in loop.cmds
        assert loop.node.codec.rejected["sender"] == 200
        q_ref, dq_ref = _reference(sc, loop)
        q, dq = _plant_after_one_tick(loop)
        assert np.array_equal(q, q_ref) and np.array_equal(dq, dq_ref)
    finally:
        loop.node.close()
        loop.node.bus.close()


@pytest.mark.timeout(60)
def test_router_process_counts_what_its_acl_denied(sc, pki, tmp_path: Path) -> None:
    acl = tmp_path / "acl.json"
    acl.write_text(json.dumps(acl_config(sc, RUN)))
    counts = tmp_path / "router-acl.json"
    ep = f"tls/127.0.0.1:{free_port()}"
    router = subprocess.Popen([sys.executable, "-m", "corral.cli", "router", "--listen", ep, "--pki", str(pki.dir),
                               "--acl", str(acl), "--acl-log", "--acl-count", str(counts)],
                              cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + WAIT_S
        attacker = None
        while attacker is None:  # the router needs a moment to listen
            try:
                attacker = _client(ep, pki.dir, "agent-5")
            except zenoh.ZError:
                assert time.monotonic() < deadline and router.poll() is None, "router did not come up"
        # the world hears agent-5's own command key: a marker there, put on the attacker's session after
        # the forgeries, arrives once the router has taken (and traced) every one of them
        heard: list[bytes] = []
        world = _client(ep, pki.dir, "world")
        world.declare_subscriber(f"corral/{RUN}/agent/5/cmd", lambda s: heard.append(bytes(s.payload)))
        # the world also listens on follower 3's key, as in a run: the forgeries then have a subscriber, so
        # Zenoh sends every one of them to the router (none is filtered at the publisher) and none may arrive
        forged: list[bytes] = []
        world.declare_subscriber(f"corral/{RUN}/agent/3/cmd", lambda s: forged.append(bytes(s.payload)))
        block = zenoh.CongestionControl.BLOCK  # the attacker's puts must all leave, not be dropped at its queue
        own = attacker.declare_publisher(f"corral/{RUN}/agent/5/cmd", congestion_control=block)
        while not heard:  # routing settled
            assert time.monotonic() < deadline, "the world never heard agent-5's own key"
            own.put(b"start")
            time.sleep(0.05)
        pub = attacker.declare_publisher(f"corral/{RUN}/agent/3/cmd", congestion_control=block)
        for _ in range(50):
            pub.put(b"forged")
        own.put(b"end")
        while heard[-1] != b"end":
            assert time.monotonic() < deadline, "the end marker never arrived"
            time.sleep(0.01)
        attacker.close()
        world.close()
        assert not forged  # the router's access control dropped every forgery
    finally:
        router.terminate()
        out, _ = router.communicate(timeout=WAIT_S)
    assert router.returncode == 0, out.decode()[-2000:]
    c = json.loads(counts.read_text())
    rows = {(r["subject"], r["key"], r["flow"]): r["messages"] for r in c["by_rule"]}
    assert rows[("agent-5", f"corral/{RUN}/agent/3/cmd", "ingress")] == 50, c
    assert c["denied"] == c["denied_ingress"] == 50
    assert b"access_control" not in out  # the trace lines are counted, not logged


def _attack_run(out: Path, launcher: subprocess.Popen, name: str = "agent-2", target: int = 1,
                scenario: Path = CROSSING) -> int:
    """Issue 11's attack on a running secure run: read DIR/bus.json, connect with follower ``name``'s own
    certificate (from DIR/pki) and put forged commands tau = [60, 60] on follower ``target``'s command key
    until the run is over; returns how many were put."""
    deadline = time.monotonic() + 60
    while not (out / "bus.json").is_file() or not json.loads((out / "bus.json").read_text() or "{}").get("on"):
        assert launcher.poll() is None and time.monotonic() < deadline, "the run never published bus.json"
        time.sleep(0.05)
    bus = json.loads((out / "bus.json").read_text())
    attacker = None
    while attacker is None:
        try:
            attacker = _client(bus["endpoints"][0], Path(bus["pki"]), name)
        except zenoh.ZError:
            assert time.monotonic() < deadline, "could not connect to the run's router"
    pub = attacker.declare_publisher(f"{bus['keys'][:-3]}/agent/{target}/cmd")
    nb = len(barrier_names(load_scenario(scenario)))  # well-formed: were it let through, the world would apply it
    n = 0
    try:
        while launcher.poll() is None and time.monotonic() < deadline + 120:
            pub.put(_forge([60.0, 60.0], target, f"agent-{target}", 0, nb))
            n += 1
            time.sleep(0.001)
            if n % 100 == 0 and not json.loads((out / "bus.json").read_text() or '{"on": true}').get("on", True):
                break  # the router is gone: further puts count nowhere
    finally:
        attacker.close()
    return n


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_secure_lockstep_run_under_attack_has_the_inproc_digest(tmp_path: Path) -> None:
    """The secure lockstep run, attacked as in issue 11 by a holder of follower 2's certificate, has the
    in-process digest, and the router counted the forged commands it denied."""
    out = tmp_path / "secure"
    launcher = subprocess.Popen([sys.executable, "-m", "corral.cli", "run", str(CROSSING), "--duration", "2",
                                 "--secure", "--out", str(out), "--quiet"], cwd=ROOT, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
    try:
        forged = _attack_run(out, launcher)
        _, err = launcher.communicate(timeout=200)
    finally:
        if launcher.poll() is None:
            launcher.kill()
    assert launcher.returncode == 0, err[-2000:]
    s = json.loads((out / "summary.json").read_text())
    ref = tmp_path / "inproc"
    r = subprocess.run([sys.executable, "-m", "corral.cli", "run", str(CROSSING), "--duration", "2", "--transport",
                        "inproc", "--out", str(ref), "--quiet"], cwd=ROOT, capture_output=True, text=True, timeout=200)
    assert r.returncode == 0, r.stderr[-2000:]
    assert s["status"] == "ok" and s["digest"] == json.loads((ref / "summary.json").read_text())["digest"]
    sec = s["security"]
    assert sec["tls"] and sec["acl"] and sec["rejected_by_node"] == 0, sec
    rows = {(r["subject"], r["key"]): r["messages"] for r in sec["denied_detail"]}
    # puts made before the attacker's session learnt of the world's subscription never leave it (Zenoh's
    # write-side filtering), nor do those after the router stopped: every denied one was put, not every one
    assert forged > 100 and 100 <= rows[("agent-2", f"corral/{s['run_id']}/agent/1/cmd")] <= forged, (forged, rows)
    assert sec["denied_by_rule"] == sum(rows.values())
    assert s["bus"]["endpoint"].startswith("tls/127.0.0.1:")
    bus = json.loads((out / "bus.json").read_text())
    assert bus["endpoints"] == [s["bus"]["endpoint"]] and bus["on"] is False and bus["ended_at"] >= bus["started_at"]
    for name in ("ca", "router", "world", "agent-1", "recorder", "launcher"):
        assert (out / "pki" / f"{name}.crt").is_file()
    assert (out / "pki" / "world.key").stat().st_mode & 0o077 == 0


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_secure_lockstep_run_has_the_plain_run_digest(tmp_path: Path) -> None:
    digests = {}
    for mode in ("plain", "secure"):
        out = tmp_path / mode
        r = subprocess.run([sys.executable, "-m", "corral.cli", "run", str(PAPER), "--duration", "2", "--out", str(out),
                            "--quiet", "--uncertified"] + (["--secure"] if mode == "secure" else []),
                           cwd=ROOT, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr[-2000:]
        digests[mode] = json.loads((out / "summary.json").read_text())["digest"]
    assert digests["plain"] is not None and digests["plain"] == digests["secure"]


@pytest.mark.timeout(60)
def test_a_control_message_in_anothers_name_is_rejected_by_the_world(sc, pki, secure_router) -> None:
    """agent-5 may put on ctl/agent-5; an ``abort`` there signed "launcher" would end the run (the world obeys
    an abort from anyone) -- the world refuses it (``sender``); agent-5's own ``ready`` there it takes."""
    from wire.messages import CtlMsg

    ep = secure_router(True)
    world_bus = ZenohBus(_client(ep, pki.dir, "world"))
    attacker = _client(ep, pki.dir, "agent-5")
    loop = WorldLoop(Node("world", RUN, world_bus), sc, RunOptions(), expect=["agent-5"], out=None)
    try:
        pub = attacker.declare_publisher(f"corral/{RUN}/ctl/agent-5")
        deadline = time.monotonic() + WAIT_S
        while "agent-5" not in loop.sup.ready:  # the positive control: its own ready, in its own name
            assert time.monotonic() < deadline, "agent-5's ready never reached the world"
            pub.put(encode(CtlMsg(Header("agent-5", 1, -1, time.time()), "ready")))
            loop.drain(0.05)
        pub.put(encode(CtlMsg(Header("launcher", 1, 0, time.time()), "abort", "forged")))
        pub.put(encode(CtlMsg(Header("agent-3", 1, -1, time.time()), "ready")))
        while loop.node.codec.rejected["sender"] < 2:  # raises Stop if the abort were obeyed
            assert time.monotonic() < deadline, f"rejections: {dict(loop.node.codec.rejected)}"
            loop.drain(0.05)
        assert "agent-3" not in loop.sup.ready
    finally:
        attacker.close()
        loop.node.close()
        world_bus.close()
