"""Read what a soak run left behind into a :class:`corral.soak.verdict.Evidence` (the I/O side)."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
from mcap.records import Channel, Footer, Message
from mcap.stream_reader import StreamReader

from corral.record.segments import segments
from wire.codec import Codec
from wire.messages import ReportMsg

from .inject import Injector
from .schedule import Fault
from .verdict import Evidence

__all__ = ["check_segment", "gather"]

log = logging.getLogger("corral.soak")


def check_segment(path: Path, t0_wall: float, speed: float, garbage: list[tuple[float, float]]) -> dict:
    """Stream one recording segment: messages, whether it is complete, the error that ends a torn one, and
    the messages the codec rejects as non-finite -- split into those published inside a garbage window
    (the rogue's, recorded raw as the recorder records everything) and the others (the run's own)."""
    codec = Codec(64 << 20)
    out = {"path": path.name, "messages": 0, "complete": False, "error": None, "nonfinite": 0, "nonfinite_own": 0}
    msgpack_channels: set[int] = set()
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, validate_crcs=True, record_size_limit=1 << 31).records:
                if isinstance(rec, Channel) and rec.message_encoding == "msgpack":
                    msgpack_channels.add(rec.id)
                elif isinstance(rec, Message):
                    out["messages"] += 1
                    if rec.channel_id in msgpack_channels:
                        before = codec.rejected["nonfinite"]
                        codec.decode(rec.data)
                        if codec.rejected["nonfinite"] > before:
                            out["nonfinite"] += 1
                            t_sim = (rec.publish_time / 1e9 - t0_wall) * speed
                            if not any(a - 1.0 <= t_sim <= b + 1.0 for a, b in garbage):
                                out["nonfinite_own"] += 1
                elif isinstance(rec, Footer):
                    out["complete"] = True
        except Exception as exc:  # a torn tail (SIGKILL, full disk): readable up to the last whole chunk
            out["error"] = f"{type(exc).__name__}: {exc}"
    # a torn tail is what a killed recorder or a refused write leaves: fine if everything before it reads
    out["torn_tail_ok"] = not out["complete"] and out["messages"] > 0
    return out


def _reports(folder: Path) -> dict[str, ReportMsg]:
    codec, out = Codec(64 << 20), {}
    for p in sorted(folder.glob("*.msgpack")):
        rep = codec.decode(p.read_bytes(), ReportMsg, str(p))
        if rep is not None:
            out[rep.proc] = rep
    return out


def _checkpoints(folder: Path, reported: dict[str, int]) -> list[dict]:
    """The checkpoints of every agent incarnation whose final report is not in ``reported`` (proc ->
    incarnation): a SIGKILLed follower's detections survive it (unreadable files are skipped)."""
    out = []
    for p in sorted(folder.glob("*.detect.json")):
        try:
            body = json.loads(p.read_text())
            proc, inc = str(body["proc"]), int(body["incarnation"])
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if reported.get(proc) != inc:
            out.append(body)
    return out


def _pairs(rows: list, into: dict[int, int]) -> None:
    for k, n in rows or []:
        into[int(k)] = into.get(int(k), 0) + int(n)


def gather(out: Path, faults: list[Fault], inj: Injector, dt: float, duration_s: float, t0_wall: float,
           speed: float) -> Evidence:
    """The evidence of the run in ``out`` (missing pieces stay empty: the verdict says what is missing)."""
    summary = {}
    if (out / "summary.json").is_file():
        summary = json.loads((out / "summary.json").read_text())
    t = s = err = np.zeros(0)
    if (out / "timeseries.npz").is_file():
        z = np.load(out / "timeseries.npz")
        t, s, err = z["t"], z["s"], z["err"]
    reps = _reports(out / "reports")
    world = reps.get("world")
    sup = (world.body.get("supervision") if world is not None else None) or {}
    per_s = {}
    for name in ("stale", "brake", "world_miss", "clock_skew"):
        per_s[name] = {}
        _pairs(sup.get(f"{name}_per_s", []), per_s[name])
    rejected: dict[int, int] = {}
    _pairs(sup.get("rejected_at", []), rejected)
    detections: dict[str, dict[int, int]] = {}
    for name, rep in reps.items():
        if not name.startswith("agent-"):
            continue
        _pairs(rep.body.get("rejected_at", []), rejected)
        for kind, rows in (rep.body.get("detections") or {}).items():
            _pairs(rows, detections.setdefault(kind, {}))
    # the incarnations that sent no report (killed): their last checkpoint (agent.process.loop.AgentLoop.checkpoint)
    for body in _checkpoints(out / "reports", {n: r.hdr.incarnation for n, r in reps.items()}):
        _pairs(body.get("rejected_at", []), rejected)
        for kind, rows in (body.get("detections") or {}).items():
            _pairs(rows, detections.setdefault(kind, {}))
    events = []
    path = out / "logs" / "recorder-events.jsonl"
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                ev = json.loads(line)
            except ValueError:
                continue
            ev["t_sim"] = (ev["t_wall"] - t0_wall) * speed
            events.append(ev)
    garbage = [(f.t_start, f.t_end) for f in faults if f.kind == "garbage"]
    segs = []
    for p in segments(out):
        seg = check_segment(p, t0_wall, speed, garbage)
        seg["segment"] = int(p.name.split(".")[1]) if p.name.split(".")[1].isdigit() else 0
        segs.append(seg)
    return Evidence(faults=faults, dt=dt, duration_s=duration_s, t=t, s=s, err=err, timeline=sup.get("timeline", []),
                    per_s=per_s, detections=detections, rejected_at=rejected, recorder_events=events, segments=segs,
                    rss=inj.rss, summary=summary, progress_gap_s=inj.progress_gap_s,
                    garbage_puts=sum(a.puts for a in inj.done),
                    rss_from_wall=t0_wall + (faults[0].t_start if faults else 0.0) / speed)
