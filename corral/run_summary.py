"""What the launcher hears from a run, and the ``summary.json`` it builds from that.

While the run goes on the launcher collects, in a :class:`RunState`, every
process's end-of-run report and the world's control messages (progress, abort,
lost followers, start, stop); reports that did not make it onto the bus before a
process exited are read from the files the nodes wrote
(:func:`read_report_files`).  :func:`build_summary` turns the reports into the
same summary as the in-process run plus the transport's counters, and
:func:`write_delays` writes every recorded per-message delay to ``delays.npz``.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from runtime.conf import RunOptions
from runtime.metrics import digest_of
from runtime.node import Node
from wire.codec import Codec
from wire.derived import barrier_names
from wire.keys import agent_proc
from wire.messages import CtlMsg, ReportMsg
from wire.scenario import Scenario

__all__ = ["RunState", "read_report_files", "build_summary", "security_summary", "write_delays", "METRIC_KEYS"]

#: the world's metric keys of summary.json (``Metrics.summary``): present even when the world never reported
METRIC_KEYS = ("containment_error", "min_s", "violations", "violating_pairs", "qp", "tau_max", "min_pair_distance",
               "pair_violations", "violating_follower_pairs",
               "timing_us", "stale_inputs", "safe_behaviour", "events", "ticks_done", "plant_faults")

# the launcher's logger: these lines belong to its log, as before the split
log = logging.getLogger("corral.launcher")


@dataclass
class RunState:
    """Everything the launcher has heard on the bus so far."""

    reports: dict[str, ReportMsg] = field(default_factory=dict)
    progress: tuple[int, int] = (0, 1)
    world_abort: str = ""
    lost: list[str] = field(default_factory=list)
    stopped: bool = False
    started: bool = False
    t0_wall: float = 0.0  # the run's shared start time (the world's ``start``)

    def handle(self, node: Node, tag: str, key: str, data: bytes) -> None:
        """Take one inbound ``(tag, key, data)`` of the launcher's subscriptions into account."""
        if tag == "report":
            rep = node.codec.decode(data, ReportMsg, key)
            if rep is not None:
                self.reports[rep.proc] = rep
        elif tag == "ctl":
            msg = node.codec.decode(data, CtlMsg, key)
            if msg is None:
                return
            if msg.what == "progress":
                self.progress = (msg.hdr.seq, max(msg.value, 1))
            elif msg.what == "abort" and not self.world_abort:
                self.world_abort = f"{msg.hdr.sender}: {msg.reason}"
            elif msg.what == "lost":
                self.lost.append(msg.reason)
            elif msg.what == "stop":
                self.stopped = True
            elif msg.what == "start":
                self.started = True
                self.t0_wall = msg.t0_wall

    def pump(self, node: Node, timeout_s: float = 0.05) -> None:
        """Handle at most one inbound message, waiting up to ``timeout_s`` for it."""
        item = node.inbound.get(timeout_s)
        if item is not None:
            self.handle(node, *item)


def read_report_files(folder: Path, st: RunState, codec: Codec) -> None:
    """Reports that did not arrive on the bus, from the files the nodes wrote."""
    for path in sorted(folder.glob("*.msgpack")):
        if path.stem not in st.reports:
            rep = codec.decode(path.read_bytes(), ReportMsg, str(path))
            if rep is not None:
                st.reports[rep.proc] = rep
                log.info("report of %s read from %s", rep.proc, path)


def build_summary(sc: Scenario, conf: RunOptions, reports: dict[str, ReportMsg], kids: list[tuple[str, int | None, str]],
                  wall_s: float, n: int, failure: str, lost: list[str]) -> dict:
    """summary.json: the world's metrics plus digest, messages, deadline misses and per-process details."""
    world = reports.get("world")
    summary: dict = dict(world.body) if world is not None else {}
    # a failed run without the world's report still has every key of the contract (None: not measured)
    for key in METRIC_KEYS:
        summary.setdefault(key, None)
    agents = [reports.get(agent_proc(f)) for f in sc.follower_ids]
    digest = None
    if world is not None and world.status == "ok" and all(a is not None and a.status == "ok" for a in agents):
        digest = digest_of(np.asarray(world.final_q, dtype=float), np.asarray(world.final_dq, dtype=float),
                           *[np.asarray(a.state_vector, dtype=float) for a in agents if a is not None])
    senders = [r for name, r in reports.items() if name.startswith(("agent-", "leader"))]
    receivers = [a for a in agents if a is not None]
    total = lambda reps, key: int(sum(r.counters.get(key, 0) for r in reps))  # noqa: E731
    messages = {"sent": total(senders, "sent"), "delivered": total(receivers, "delivered"),
                "dropped": total(receivers, "dropped"), "rejected": total(reports.values(), "rejected"),
                "duplicated": total(receivers, "duplicated"), "late": total(receivers, "late"),
                "pending_at_end": total(receivers, "pending"),
                "rejected_by_reason": {k[9:]: total(reports.values(), k) for k in
                                       ("rejected_oversize", "rejected_malformed", "rejected_schema", "rejected_kind",
                                        "rejected_nonfinite", "rejected_shape", "rejected_sender")}}
    def worst(key: str, fn) -> float | None:  # noqa: ANN001
        vals = [r.stats[key] for r in receivers if key in r.stats]
        return float(fn(vals)) if vals else None
    jit = [r.stats["jitter_p99_us"] for r in reports.values() if "jitter_p99_us" in r.stats and r.proc != "launcher"]
    summary.update({
        "status": "failed" if failure else "ok", "failure": failure or None, "lost": lost,
        "wall_s": wall_s, "steps": int(summary["ticks_done"] if summary["ticks_done"] is not None else 0),
        "digest": digest, "transport": "zenoh",
        "clock": conf.clock, "speed": conf.speed if conf.clock == "realtime" else None,
        "filter": sc.safety.filter, "barrier": sc.safety.barrier, "seed": sc.run.seed,
        "duration_s": n * sc.run.control_period_s, "barriers": barrier_names(sc), "messages": messages,
        "deadline_misses": total(reports.values(), "deadline_misses"),
        "stale_commands": total([world] if world is not None else [], "stale_cmds"),
        "delays": {"n": int(sum(r.stats.get("delay_n", 0) for r in receivers)),
                   "tick_err_min_s": worst("delay_tick_err_min_s", min), "tick_err_max_s": worst("delay_tick_err_max_s", max),
                   "wall_err_min_s": worst("delay_wall_err_min_s", min), "wall_err_max_s": worst("delay_wall_err_max_s", max)},
        "loop_jitter_us": {"p99_max": max(jit) if jit else None, "p99_median": float(np.median(jit)) if jit else None},
        "processes": {name: {"rc": rc, "exit": cause, "status": reports[name].status if name in reports else None,
                             "reason": reports[name].reason if name in reports else None,
                             "counters": dict(reports[name].counters) if name in reports else {},
                             "stats": dict(reports[name].stats) if name in reports else {}}
                      for name, rc, cause in kids},
    })
    return summary


def security_summary(tls: bool, acl: bool, reports: dict[str, ReportMsg], acl_counts: Path | None) -> dict:
    """``summary["security"]``: whether links were mutual TLS and the router enforced access control,
    what the router's ACL denied, and what the nodes rejected themselves.

    ``denied_by_rule`` is the number of messages Zenoh's access control dropped, counted by the
    router from its trace of ACL decisions (``runtime.router.AclAudit``, written to
    ``acl_counts``); None when it was not counted (no ACL, or ``--no-acl-audit``).
    ``rejected_by_node`` is the sum of the nodes' codec rejections (every reason);
    ``rejected_by_node_reason`` breaks it down -- ``sender`` is the check the ACL cannot make
    (a payload whose header sender or agent id is not the owner of its key).
    """
    denied = None
    detail: dict = {}
    if acl and acl_counts is not None:
        try:
            detail = json.loads(acl_counts.read_text())
            denied = int(detail.get("denied", 0))
        except (OSError, ValueError) as exc:
            log.warning("router's ACL counts %s unreadable: %s", acl_counts, exc)
    nodes = [r for name, r in reports.items() if name != "launcher"]
    reasons = {k[9:]: int(sum(r.counters.get(k, 0) for r in nodes)) for k in
               ("rejected_oversize", "rejected_malformed", "rejected_schema", "rejected_kind", "rejected_nonfinite",
                "rejected_shape", "rejected_sender")}
    return {"tls": tls, "acl": acl, "denied_by_rule": denied,
            "denied_detail": detail.get("by_rule", []) if detail else [],
            "rejected_by_node": int(sum(r.counters.get("rejected", 0) for r in nodes)),
            "rejected_by_node_reason": reasons}


def write_delays(out: Path, reports: dict[str, ReportMsg]) -> None:
    """``delays.npz``: the agents' per-message delay records, one row each, with the receiver's id first."""
    rows = []
    for name, rep in reports.items():
        if name.startswith("agent-") and rep.delays:
            a = np.asarray(rep.delays, dtype=float)
            rows.append(np.column_stack([np.full(len(a), float(name[6:])), a]))
    if rows:
        np.savez_compressed(out / "delays.npz", delays=np.concatenate(rows),
                            columns=np.array(["dst", "src", "seq", "configured_s", "tick_delay_s", "wall_delay_s"]))
