"""The soak's I/O: apply and heal each fault of the schedule on the running processes.

:class:`Injector` is the launcher's :class:`~corral.launcher.LaunchHooks`: every ~50 ms of
the launcher's loop it looks at the run's simulated time (from the world's shared start
time) and applies or heals the faults due:

* ``kill``: SIGKILL of an agent's process group; healed by a restart with a new
  incarnation that rejoins the running swarm (``corral agent --rejoin T0``);
* ``pause``: SIGSTOP of an agent's or the leaders' group, healed by SIGCONT;
* the network kinds: nothing to do here -- every agent was started with the plan
  (:func:`corral.soak.schedule.net_plan`) and applies it to its own in-links;
* ``garbage``: a rogue Zenoh session puts malformed, wrongly typed, NaN-carrying and
  oversized payloads on every key of the run (plain bus only: on a ``--secure`` bus the
  router's access control would refuse the rogue session outright);
* ``disk_full``: SIGUSR1 to the recorder (its stream refuses writes with ENOSPC from
  then on) and SIGUSR2 to heal (space is back: it starts a new segment);
* ``recorder_kill``: SIGKILL of the recorder, healed by a restart into a new segment.

It also samples every child's resident set size (``/proc/<pid>/status``) for the RSS
invariant, and logs what it did with the wall and simulated times.
"""

from __future__ import annotations

import json
import logging
import math
import os
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from corral.launcher import RECORDER
from corral.processes import Child
from corral.run_summary import RunState
from runtime.bus import BusConf, ZenohBus, open_bus
from runtime.node import Node
from wire.codec import encode
from wire.messages import CmdMsg, CtlMsg, Header, StateMsg, TickMsg
from wire.scenario import Scenario

from .schedule import Fault

__all__ = ["Injector", "rss_mb"]

log = logging.getLogger("corral.soak")

RSS_EVERY_S = 2.0
GARBAGE_EVERY_S = 0.1
OVERSIZE_BYTES = 3 << 19  # 1.5 MiB: past every node's 1 MiB payload limit


def rss_mb(pid: int) -> float | None:
    """The resident anonymous memory of ``pid`` in MB (``RssAnon`` in ``/proc/PID/status``), None if gone.

    Not ``VmRSS``: that counts the pages of shared memory a process maps, and Zenoh moves large
    payloads (the garbage nemesis' 1.5 MiB puts) through shared-memory segments that every receiver
    maps (two of 16 MB each in a 1 h soak: +32 MB of "RSS" in every process at once, the same pages).
    A process's own growth -- a leak, a queue that fills -- is anonymous memory.
    """
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("RssAnon:"):
                    return int(line.split()[1]) / 1024.0
    except (OSError, ValueError):
        return None
    return None


@dataclass
class Applied:
    """What the injector did for one fault (wall times; simulated times are the schedule's)."""

    fault: Fault
    applied_wall: float = 0.0
    healed_wall: float = 0.0
    note: str = ""
    puts: int = 0


@dataclass
class Injector:
    """Apply and heal ``faults`` on the run's children (see the module docstring)."""

    sc: Scenario
    faults: list[Fault]
    speed: float = 1.0
    done: list[Applied] = field(default_factory=list)
    rss: dict[str, list[list[float]]] = field(default_factory=dict)
    excused_kids: list[Child] = field(default_factory=list)
    restarts: dict[str, int] = field(default_factory=dict)
    progress_gap_s: float = 0.0

    def attach(self, kids: list[Child], node: Node, st: RunState, out: Path) -> None:
        self.kids, self.node, self.st, self.out = kids, node, st, out
        self._next = 0
        self._active: Applied | None = None
        self._rogue: ZenohBus | None = None
        self._own_rogue = False
        self._pubs: dict[str, object] = {}
        self._next_rss = 0.0
        self._garbage_stop = threading.Event()
        self._garbage_thread: threading.Thread | None = None
        self._last_progress = (0, time.monotonic())

    # -- the launcher's hooks -------------------------------------------------------------
    def excused(self, child: Child) -> bool:
        return any(child is c for c in self.excused_kids)

    def poll(self) -> None:
        now = time.monotonic()
        if now >= self._next_rss:
            self._sample_rss(now)
            self._next_rss = now + RSS_EVERY_S
        if not self.st.started or not self.st.t0_wall:
            return
        if self._rogue is None and any(f.kind == "garbage" for f in self.faults[self._next:]):
            self._prepare_rogue()  # in the warm-up, not in the window: opening a session can take a second
        k, t_mono = self._last_progress
        if self.st.progress[0] != k:
            self.progress_gap_s = max(self.progress_gap_s, now - t_mono)
            self._last_progress = (self.st.progress[0], now)
        t_sim = (time.time() - self.st.t0_wall) * self.speed
        act = self._active
        if act is not None:
            if t_sim >= act.fault.t_end:
                self._heal(act)
                self._active = None
        if self._active is None and self._next < len(self.faults) and t_sim >= self.faults[self._next].t_start:
            act = Applied(self.faults[self._next], applied_wall=time.time())
            self._next += 1
            self._apply(act)
            self._active = act
            self.done.append(act)

    def close(self) -> None:
        """Heal whatever is still applied (a run that ended early) and leave the bus."""
        if self._active is not None:
            self._heal(self._active)
            self._active = None
        self._stop_garbage()
        if self._rogue is not None and self._own_rogue:
            self._rogue.close()
        self._rogue = None

    # -- faults ----------------------------------------------------------------------------
    def _kid(self, name: str) -> Child | None:
        return next((c for c in self.kids if c.name == name), None)

    def _apply(self, act: Applied) -> None:
        f = act.fault
        log.info("soak: apply %s on %s (t = %.2f s)", f.kind, f.target, f.t_start)
        kid = self._kid(f.target) if f.kind in ("kill", "pause") else self._kid(RECORDER)
        if f.kind in ("kill", "recorder_kill") and kid is not None:
            self.excused_kids.append(kid)
            kid.signal_group(signal.SIGKILL)
        elif f.kind == "pause" and kid is not None:
            kid.signal_group(signal.SIGSTOP)
        elif f.kind == "disk_full" and kid is not None:
            kid.signal_group(signal.SIGUSR1)
        elif f.kind == "garbage":  # on its own thread: blocking puts must not hold up the supervisor
            self._garbage_stop.clear()
            self._garbage_thread = threading.Thread(target=self._garbage_loop, args=(act,), name="soak-garbage",
                                                    daemon=True)
            self._garbage_thread.start()
        if f.kind in ("kill", "pause", "recorder_kill", "disk_full") and kid is None:
            act.note = f"no process {f.target}"

    def _heal(self, act: Applied) -> None:
        f = act.fault
        act.healed_wall = time.time()
        log.info("soak: heal %s on %s (t = %.2f s)", f.kind, f.target, f.t_end)
        if f.kind == "garbage":
            self._stop_garbage()
        elif f.kind == "pause":
            kid = self._kid(f.target)
            if kid is not None:
                kid.signal_group(signal.SIGCONT)
        elif f.kind == "disk_full":
            kid = self._kid(RECORDER)
            if kid is not None:
                kid.signal_group(signal.SIGUSR2)
        elif f.kind in ("kill", "recorder_kill"):
            name = f.target if f.kind == "kill" else RECORDER
            act.note = self._restart(name)

    def _restart(self, name: str) -> str:
        """Start ``name`` again: an agent rejoins the running swarm, the recorder writes a new segment."""
        i = next((j for j, c in enumerate(self.kids) if c.name == name), None)
        if i is None:
            return f"no process {name} to restart"
        old = self.kids[i]
        old.poll()
        if old.log_file is not None:
            old.log_file.close()
        n = self.restarts[name] = self.restarts.get(name, 0) + 1
        argv = [a for a in old.argv]
        if name == RECORDER:
            argv = _without(argv, "--segment") + ["--segment", str(n)]
        else:
            argv = _without(argv, "--rejoin") + ["--rejoin", repr(self.st.t0_wall)]
        new = Child(name, argv, old.log_path.with_name(f"{name}.{n}.log"), nice=old.nice)
        new.start()
        self.kids[i] = new
        return f"restarted as pid {new.proc.pid if new.proc else '?'} (restart {n})"

    def _stop_garbage(self) -> None:
        self._garbage_stop.set()
        if self._garbage_thread is not None:
            self._garbage_thread.join(10.0)
            self._garbage_thread = None

    def _garbage_loop(self, act: Applied) -> None:
        oversize = True
        try:
            while not self._garbage_stop.is_set():
                self._garbage(act, oversize)
                oversize = False  # the 1.5 MiB payloads once per window: enough to be counted, not a flood
                self._garbage_stop.wait(GARBAGE_EVERY_S)
        except Exception as exc:  # the rogue's own trouble must not end the soak
            act.note = f"garbage stopped: {exc}"
            log.warning("soak: %s", act.note)

    def _prepare_rogue(self) -> None:
        """Open the rogue session and declare its publishers on every key of the run, before any garbage
        window: under load a session's opening and the routing of new publishers take longer than a
        short window, and garbage that never arrives in its window is a fault nobody could detect."""
        self._rogue, self._own_rogue = _rogue_bus(self.out, self.node)
        keys = self.node.keys
        names = [keys.tick, keys.ctl("world"), keys.ctl("launcher")]
        names += [k for fid in self.sc.follower_ids for k in (keys.agent_state(fid), keys.agent_cmd(fid))]
        names += [keys.leader_state(lid) for lid in self.sc.leader_ids]
        for key in names:
            self._pubs[key] = self._rogue.publisher(key)

    def _garbage(self, act: Applied, oversize: bool = False) -> None:
        """One round of garbage on every key of the run, from a rogue session."""
        if self._rogue is None:
            self._prepare_rogue()
        assert self._rogue is not None
        keys = self.node.keys
        ids, leaders = self.sc.follower_ids, self.sc.leader_ids
        nan = math.nan
        hdr = lambda who: Header(who, 1, 10**9, time.time())
        m = len(ids)
        payloads: dict[str, list[bytes]] = {
            keys.tick: [encode(TickMsg(hdr("world"), 0.0, [[nan, 0.0]] * m, [[0.0, 0.0]] * m, [], [], []))],
            keys.ctl("world"): [encode(CtlMsg(hdr("world"), "garbage", t0_wall=nan))],
            keys.ctl("launcher"): [encode(CtlMsg(hdr("launcher"), "garbage", t0_wall=nan))],
        }
        for fid in ids:
            payloads[keys.agent_state(fid)] = [encode(StateMsg(hdr(f"agent-{fid}"), fid, [nan, 0.0], [0.0, 0.0],
                                                               [0.0, 0.0]))]
            payloads[keys.agent_cmd(fid)] = [encode(CmdMsg(hdr(f"agent-{fid}"), fid, [nan, 1e308], "nominal", [nan],
                                                           0, 0, 0))]
        for lid in leaders:
            payloads[keys.leader_state(lid)] = [encode(StateMsg(hdr("leaders"), lid, [nan, nan], [0.0, 0.0],
                                                                [0.0, 0.0]))]
        junk = [os.urandom(48), b"\x82\xa4kind\xa5state\xa1x\x01", b"\xc1" * 16]
        for key, extra in payloads.items():
            pub = self._pubs.get(key)
            if pub is None:
                pub = self._pubs[key] = self._rogue.publisher(key)
            for data in extra + junk + ([bytes(OVERSIZE_BYTES)] if oversize else []):
                pub(data)  # type: ignore[operator]
                act.puts += 1

    def _sample_rss(self, _now: float) -> None:
        t = time.time()  # wall time: the verdict compares it with the run's start
        for c in self.kids:
            if c.proc is None or c.poll() is not None:
                continue
            mb = rss_mb(c.proc.pid)
            if mb is not None:
                self.rss.setdefault(c.name, []).append([round(t, 2), round(mb, 2), c.proc.pid])


def _without(argv: list[str], flag: str) -> list[str]:
    """``argv`` without ``flag`` and its value."""
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
            continue
        if a == flag:
            skip = True
            continue
        out.append(a)
    return out


def _rogue_bus(out: Path, node: Node) -> tuple[ZenohBus, bool]:
    """A Zenoh session of its own (the rogue participant), on the run's router (``DIR/bus.json``); and
    whether it is its own (False: the launcher's session, when there is no router to join)."""
    try:
        doc = json.loads((out / "bus.json").read_text())
        return open_bus(BusConf(mode="client", listen=(), connect=tuple(doc["endpoints"]))), True
    except (OSError, ValueError, KeyError):
        log.warning("soak: no DIR/bus.json; the garbage goes out from the launcher's own session")
        return node.bus, False  # type: ignore[return-value]
