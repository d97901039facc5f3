"""Live Rerun view of a run: one recording, the simulation timeline, a default blueprint.

:class:`RerunSink` receives the recorded frames of a run (``frame(dict)``, every
recorded tick) and logs them on a background thread, so the control loop only
pays for a snapshot and a non-blocking queue put.  Geometry (agents, leaders and
their hull, trails, obstacles and danger circles) is logged per frame; the time
series (containment error, every s_k, QP activity, link delays, torques) are
buffered and sent with :func:`rerun.send_columns` in batches.

Entity layout (all on timeline ``sim``, a duration in seconds)::

    /world/followers        Points2D   (colored by id, labelled F<id>)
    /world/targets          Points2D   containment targets -(L1^-1 L2) q_L
    /world/leaders          Points2D
    /world/hull             LineStrips2D  closed convex hull of the leaders
    /world/trails           LineStrips2D  recent path of each follower
    /world/obstacles/<ob>   Points2D   centre (logged when it moves)
    /world/obstacles/<ob>/danger  LineStrips2D  danger circle |q - q_ob| = r
    /world/constraints      LineStrips2D  (static) boundaries a.q = b clipped to the workspace
    /world/workspace        Boxes2D    (static)
    /metrics/err            Scalars    one series per follower
    /metrics/s/<barrier>    Scalars    one series per follower
    /metrics/s_min          Scalars    min over followers, one series per barrier
    /metrics/qp/active      Scalars    1 where the safety filter acted, per follower
    /metrics/qp/active_count, /metrics/qp/fallbacks
    /metrics/delay          Scalars    one series per delay class (seconds)
    /metrics/tau_norm       Scalars    |tau_i|
    /events                 TextLog    filter activations, fallbacks, violations
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from wire.scenario import Scenario

from .geometry import circles, clip_halfplane_boundary, convex_hull, follower_color, workspace_bounds
from .layout import APPLICATION_ID, TIMELINE, barrier_labels, entity_name, make_blueprint, recording_id_for
from .rerun_viewer import sinks_for, viewer_sinks

__all__ = ["RerunSink", "recording_id_for", "barrier_labels", "APPLICATION_ID", "TIMELINE", "make_blueprint"]

log = logging.getLogger("corral.viz")

_STOP = object()
def strips_arrow(strips: list[np.ndarray], rr: Any) -> Any:
    """Line strips ((n_i, 2) arrays) as the Arrow array (``pa.ListArray``) of ``LineStrip2D`` components.

    rerun-sdk converts a list of strips one strip at a time in Python (``Vec2DBatch`` per strip); the
    trails, hull and danger circles would be a quarter of the in-process run's CPU that way (py-spy).  One float32 buffer and one offsets array give the same component (rerun takes an Arrow
    array of its exact type as it is)."""
    import pyarrow as pa

    batch = rr.components.LineStrip2DBatch
    flat = np.concatenate([np.asarray(st, dtype=np.float32).reshape(-1, 2) for st in strips]) if strips \
        else np.zeros((0, 2), dtype=np.float32)
    offsets = np.zeros(len(strips) + 1, dtype=np.int32)
    np.cumsum([len(st) for st in strips], out=offsets[1:])
    item_type = batch._ARROW_DATATYPE.value_type
    points = pa.FixedSizeListArray.from_arrays(pa.array(flat.ravel(), type=pa.float32()), type=item_type)
    return pa.ListArray.from_arrays(pa.array(offsets), points, type=batch._ARROW_DATATYPE)


class RerunSink:
    """Logs the frames of one run into one Rerun recording (and ``DIR/run.rrd``).

    Parameters
    ----------
    sc : Scenario
        Static information: ids, obstacle radii, constraints, delay class names.
    out_dir : Path
        Run directory; ``out_dir / "run.rrd"`` is always written.
    viewer : {"none", "spawn", "connect"}
        Also stream to a spawned viewer or to the viewer at ``url``.
    url : str or None
        gRPC URL for ``connect`` (default: Rerun's local default).
    recording_id : str or None
        Shared recording id; default :func:`recording_id_for` of ``out_dir``.
    threaded : bool
        Log from a background thread (default) or inline in :meth:`frame`.
    queue_size : int
        Frames buffered for the logging thread; beyond it frames are dropped (counted).
    batch : int
        Frames per :func:`rerun.send_columns` batch (every entity is sent in columns).
    flush_s : float
        Also send the batch when this much wall time passed (keeps a live viewer current).
    poll_s : float
        The logging thread wakes this often and logs every queued frame (no wake-up per frame).
    close_timeout_s : float
        :meth:`close` waits at most this long for an unreachable viewer.
    segment_s : float or None
        Simulated time per recording stream: past it the sink opens a new stream of the same
        recording, to ``run.1.rrd``, ``run.2.rrd``, ... (None: one stream).  The SDK's stream
        holds memory for every chunk it logged until it is disconnected (measured with
        rerun-sdk 0.47: linear growth, given back at the disconnect; upstream
        rerun-io/rerun#12623), so a soak's world must not keep one stream for hours.  The
        viewer merges the segments (same application and recording id).
    frame_period_s : float or None
        Simulated time between frames (default: 10 control periods).
    trail_s : float
        Length of the follower trails in simulated seconds.
    trail_stride : int
        A trail point (and a trail update) every this many frames.
    rrd_name : str
        File name of the recording inside ``out_dir``.
    """

    def __init__(
        self,
        sc: Scenario,
        out_dir: Path,
        viewer: str = "none",
        url: str | None = None,
        *,
        recording_id: str | None = None,
        threaded: bool = True,
        queue_size: int = 2048,
        batch: int = 128,
        trail_s: float = 30.0,
        trail_stride: int = 5,
        rrd_name: str = "run.rrd",
        flush_s: float = 1.0,
        poll_s: float = 0.1,
        close_timeout_s: float = 5.0,
        frame_period_s: float | None = None,
        segment_s: float | None = 600.0,
    ) -> None:
        import rerun as rr

        self.rr = rr
        self.sc = sc
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.path = self.out_dir / rrd_name
        self.recording_id = recording_id or recording_id_for(self.out_dir)
        self.fids = list(sc.follower_ids)
        self.lids = list(sc.leader_ids)
        self.names = barrier_labels(sc)
        self.class_names = [dc.name or f"class{i}" for i, dc in enumerate(sc.delay_class)]
        self.radii = np.array([ob.radius for ob in sc.obstacle], dtype=float)
        self.colors = np.array([follower_color(f) for f in self.fids], dtype=np.uint8)
        self.batch = max(1, int(batch))
        self.trail_stride = max(1, int(trail_stride))
        #: recorded frames come every 10 control ticks (in-process runner and world node alike)
        self.frame_period_s = float(frame_period_s or 10 * sc.run.control_period_s)
        n_trail = int(trail_s / self.frame_period_s / self.trail_stride) + 1
        self.trails: list[deque] = [deque(maxlen=max(2, n_trail)) for _ in self.fids]
        self.frames_in = 0
        self.frames_logged = 0
        self.dropped = 0
        self._cols: dict[str, tuple[str, list[float], list[Any]]] = {}
        self._ob_entities = [f"world/obstacles/{entity_name(n)}" for n in self.names[: len(sc.obstacle)]]
        self._s_entities = [f"metrics/s/{entity_name(n)}" for n in self.names]
        self._n_buffered = 0
        self._last_flush = time.monotonic()
        self.flush_s = float(flush_s)
        self._prev_active = np.zeros(len(self.fids), dtype=bool)
        self._prev_fallback = np.zeros(len(self.fids), dtype=bool)
        self._violated = np.zeros((len(self.fids), len(self.names)), dtype=bool)
        self._last_ob: np.ndarray | None = None
        self._closed = False

        self.viewer, self.url = viewer, url
        self.close_timeout_s = float(close_timeout_s)
        self.segment_s = None if segment_s is None else float(segment_s)
        self.segment_paths = [self.path]  # run.rrd, then run.1.rrd, ... (see segment_s)
        self._segment_t0: float | None = None
        self.rec = self._stream()
        #: the viewer URL this sink streams to (None: file only)
        sinks, self.live_url = viewer_sinks(rr, self.rec, self.path, viewer, url)
        self.rec.set_sinks(*sinks)
        self._announce()
        log.info("rerun: recording %s -> %s (viewer=%s)", self.recording_id, self.path, viewer)

        self._q: queue.Queue | None = None
        self._thread: threading.Thread | None = None
        self._wake = threading.Event()
        self.poll_s = float(poll_s)
        if threaded:
            self._q = queue.Queue(maxsize=queue_size)
            self._thread = threading.Thread(target=self._run, name="corral-rerun", daemon=True)
            self._thread.start()

    # ------------------------------------------------------------------ streams
    def _stream(self) -> Any:
        rec = self.rr.RecordingStream(APPLICATION_ID, recording_id=self.recording_id)
        rec.set_log_time_enabled(False)  # one timeline: simulation time
        rec.set_log_tick_enabled(False)
        return rec

    def _announce(self) -> None:
        """What every segment starts with, so that each file opens on its own too."""
        sc = self.sc
        self.rec.send_recording_name(f"{sc.name or 'corral'} {sc.safety.filter}/{sc.safety.barrier}")
        self.rec.send_blueprint(make_blueprint(sc))
        self._log_static()

    def _rotate(self, t: float) -> None:
        """Close the stream (its file complete) and go on in a new stream of the same recording."""
        self._flush_columns()
        old = self.rec
        path = self.path.with_name(f"{self.path.stem}.{len(self.segment_paths)}{self.path.suffix}")
        self.rec = self._stream()
        self.rec.set_sinks(*sinks_for(self.rr, path, self.live_url))
        self._announce()
        self.segment_paths.append(path)
        self._segment_t0 = t
        self._finish(old)
        log.info("rerun: t = %.0f s, recording goes on in %s", t, path)

    def _finish(self, rec: Any) -> None:
        """Flush and disconnect ``rec`` (its file gets its footer); bounded when a viewer is involved."""
        try:
            rec.flush(timeout_sec=self.close_timeout_s)
        except Exception as exc:  # an unreachable viewer: the file sink may still hold data
            log.warning("rerun: flush did not finish within %.0f s (%s); viewer unreachable?", self.close_timeout_s, exc)
        if self.live_url is None:
            rec.disconnect()  # finishes the file (footer)
            return
        # disconnect() waits for the gRPC sink too; do it off-thread, bounded
        th = threading.Thread(target=rec.disconnect, name="corral-rerun-close", daemon=True)
        th.start()
        th.join(self.close_timeout_s)
        if th.is_alive():
            log.warning("rerun: viewer at %s did not take the recording; %s is complete up to the last flush",
                        self.live_url, self.segment_paths[-1])

    # ------------------------------------------------------------------ static
    def _log_static(self) -> None:
        rr, rec = self.rr, self.rec
        bounds = workspace_bounds(self.sc)
        xmin, ymin, xmax, ymax = bounds
        rec.log("world/workspace", rr.Boxes2D(mins=[xmin, ymin], sizes=[xmax - xmin, ymax - ymin],
                                              colors=[(200, 200, 200)]), static=True)
        segs, labels = [], []
        for i, c in enumerate(self.sc.constraint):
            seg = clip_halfplane_boundary(np.asarray(c.a[:2]), c.b, bounds)
            if seg is not None:
                segs.append(seg)
                labels.append(f"{c.name or f'c{i + 1}'}: {c.a[0]:g} q1 + {c.a[1]:g} q2 <= {c.b:g}")
        if segs:
            rec.log("world/constraints", rr.LineStrips2D(segs, colors=[(230, 120, 0)], radii=[0.35],
                                                         labels=labels), static=True)
        names = [f"F{f}" for f in self.fids]
        # appearance of the per-frame entities is static; positions arrive in columns
        rec.log("world/followers", rr.Points2D.from_fields(colors=self.colors, radii=[0.9], labels=names,
                                                          show_labels=False), static=True)
        rec.log("world/targets", rr.Points2D.from_fields(colors=self.colors, radii=[0.35]), static=True)
        rec.log("world/leaders", rr.Points2D.from_fields(colors=[(20, 20, 20)], radii=[1.1],
                                                        labels=[f"L{i}" for i in self.lids]), static=True)
        rec.log("world/hull", rr.LineStrips2D.from_fields(colors=[(60, 60, 60)], radii=[0.25]), static=True)
        rec.log("world/trails", rr.LineStrips2D.from_fields(colors=self.colors, radii=[0.15]), static=True)
        for k, ent in enumerate(self._ob_entities):
            rec.log(ent, rr.Points2D.from_fields(colors=[(200, 30, 30)], radii=[0.6], labels=[self.names[k]]),
                    static=True)
            rec.log(f"{ent}/danger", rr.LineStrips2D.from_fields(colors=[(220, 40, 40)], radii=[0.2]), static=True)
        rec.log("metrics/err", rr.SeriesLines(names=names, colors=self.colors), static=True)
        rec.log("metrics/tau_norm", rr.SeriesLines(names=names, colors=self.colors), static=True)
        rec.log("metrics/qp/active", rr.SeriesPoints(names=names, colors=self.colors, marker_sizes=[2.0] * len(names)),
                static=True)
        for n in self.names:
            rec.log(f"metrics/s/{entity_name(n)}", rr.SeriesLines(names=names, colors=self.colors), static=True)
        if self.names:
            rec.log("metrics/s_min", rr.SeriesLines(names=self.names), static=True)
        if self.class_names:
            rec.log("metrics/delay", rr.SeriesLines(names=self.class_names), static=True)

    # ------------------------------------------------------------------ public
    def frame(self, frame: dict) -> None:
        """Hand one recorded tick to the sink (never blocks; drops are counted).

        Parameters
        ----------
        frame : dict
            The keys of a run's timeseries (t, q, target, leaders, obstacles, s, err, tau, mode, delay, ...).
        """
        self.frames_in += 1
        snap = {k: (v if isinstance(v, float) else np.array(v)) for k, v in frame.items()}
        if self._q is None:
            self._log_frame(snap)
            return
        try:
            self._q.put_nowait(snap)
        except queue.Full:
            self.dropped += 1

    def close(self) -> None:
        """Drain the queue, send the last batch, finish ``run.rrd``."""
        if self._closed:
            return
        self._closed = True
        if self._thread is not None and self._q is not None:
            self._q.put(_STOP)
            self._wake.set()
            self._thread.join()
        self._flush_columns()
        if self.dropped:
            log.warning("rerun: %d of %d frames dropped (logging thread behind)", self.dropped, self.frames_in)
        self._finish(self.rec)
        log.info("rerun: %d frames logged to %s", self.frames_logged,
                 ", ".join(str(p) for p in self.segment_paths))

    # ------------------------------------------------------------------ worker
    def _run(self) -> None:
        """Wake every ``poll_s``, log everything queued since (batching keeps GIL hand-offs rare)."""
        assert self._q is not None
        while True:
            self._wake.wait(self.poll_s)
            while True:
                try:
                    item = self._q.get_nowait()
                except queue.Empty:
                    break
                if item is _STOP:
                    return
                try:
                    self._log_frame(item)
                except Exception:  # a viewer problem must never kill the run
                    log.exception("rerun: logging a frame failed")

    def _push(self, entity: str, t: float, values: Any, kind: str = "scalars") -> None:
        """Buffer one row of ``entity`` (kind: scalars, points, strips) for the next batch."""
        buf = self._cols.get(entity)
        if buf is None:
            buf = self._cols[entity] = (kind, [], [])
        buf[1].append(t)
        buf[2].append(values)

    def _flush_columns(self) -> None:
        """Send every buffered row with one :func:`rerun.send_columns` per entity."""
        rr = self.rr
        for entity, (kind, ts, rows) in self._cols.items():
            if not ts:
                continue
            times = rr.TimeColumn(TIMELINE, duration=np.asarray(ts, dtype=float))
            if kind == "scalars":
                cols = rr.Scalars.columns(scalars=np.vstack([np.asarray(r, dtype=float).ravel() for r in rows]))
            elif kind == "points":
                cols = rr.Points2D.columns(positions=np.concatenate(rows)).partition([len(r) for r in rows])
            else:
                strips = [st for r in rows for st in r]
                cols = rr.LineStrips2D.columns(strips=strips_arrow(strips, rr)).partition([len(r) for r in rows])
            self.rec.send_columns(entity, indexes=[times], columns=cols)
            ts.clear()
            rows.clear()
        self._n_buffered = 0
        self._last_flush = time.monotonic()

    def _log_frame(self, f: dict) -> None:
        t = float(f["t"])
        if self.segment_s is not None:
            if self._segment_t0 is None:
                self._segment_t0 = t
            elif t - self._segment_t0 >= self.segment_s:
                self._rotate(t)
        q = np.asarray(f["q"], dtype=float)[:, :2]
        self._push("world/followers", t, q, "points")
        if "target" in f:
            self._push("world/targets", t, np.asarray(f["target"], dtype=float)[:, :2], "points")
        if "leaders" in f and len(f["leaders"]):
            lp = np.asarray(f["leaders"], dtype=float)[:, :2]
            self._push("world/leaders", t, lp, "points")
            hull = convex_hull(lp)
            if len(hull) >= 2:
                self._push("world/hull", t, [np.vstack([hull, hull[:1]])], "strips")
        if self.frames_logged % self.trail_stride == 0:  # the trails change (and are sent) once per stride
            for i, tr in enumerate(self.trails):
                tr.append(q[i].copy())
            if len(self.trails[0]) >= 2:
                self._push("world/trails", t, [np.array(tr) for tr in self.trails], "strips")
        if "obstacles" in f and len(self.radii):
            op = np.asarray(f["obstacles"], dtype=float)[:, :2]
            if self._last_ob is None:
                self._last_ob = np.full_like(op, np.inf)
            moved = np.any(np.abs(op - self._last_ob) > 1e-6, axis=1)
            for k in np.nonzero(moved)[0]:
                ent = self._ob_entities[k]
                self._push(ent, t, op[k : k + 1], "points")
                self._push(f"{ent}/danger", t, list(circles(op[k : k + 1], self.radii[k : k + 1], n=40)), "strips")
            self._last_ob[moved] = op[moved]
        self._log_series(t, f)
        self.frames_logged += 1
        self._n_buffered += 1
        if self._n_buffered >= self.batch or time.monotonic() - self._last_flush >= self.flush_s:
            self._flush_columns()

    def _log_series(self, t: float, f: dict) -> None:
        rr, rec = self.rr, self.rec
        m = len(self.fids)
        self._push("metrics/err", t, np.asarray(f.get("err", np.zeros(m)), dtype=float))
        s = np.asarray(f.get("s", np.zeros((m, 0))), dtype=float).reshape(m, -1)
        for j, ent in enumerate(self._s_entities[: s.shape[1]]):
            self._push(ent, t, s[:, j])
        if s.shape[1]:
            self._push("metrics/s_min", t, s.min(axis=0))
        active = np.asarray(f.get("mode", np.zeros(m)), dtype=bool).ravel()
        self._push("metrics/qp/active", t, active.astype(float))
        self._push("metrics/qp/active_count", t, [float(active.sum())])
        fallback = np.asarray(f["fallback"], dtype=bool).ravel() if "fallback" in f else np.zeros(m, dtype=bool)
        self._push("metrics/qp/fallbacks", t, [float(fallback.sum())])
        if "delay" in f and np.size(f["delay"]):
            self._push("metrics/delay", t, np.asarray(f["delay"], dtype=float))
        if "tau" in f:
            self._push("metrics/tau_norm", t, np.linalg.norm(np.asarray(f["tau"], dtype=float).reshape(m, -1), axis=1))
        # events (rare, logged directly): edges of the filter activity, fallbacks, first violation of each pair
        changed = (active != self._prev_active) | (fallback & ~self._prev_fallback)
        new = (s <= 0.0) & ~self._violated if s.size else np.zeros((m, 0), dtype=bool)
        if changed.any() or new.any():
            rec.set_time(TIMELINE, duration=t)
            for i in np.nonzero(active & ~self._prev_active)[0]:
                j = int(np.argmin(s[i])) if s.shape[1] else -1
                why = f" (closest {self.names[j]}: s={s[i, j]:.3g})" if j >= 0 else ""
                rec.log("events", rr.TextLog(f"t={t:.1f}s F{self.fids[i]} safety filter active{why}", level="INFO"))
            for i in np.nonzero(~active & self._prev_active)[0]:
                rec.log("events", rr.TextLog(f"t={t:.1f}s F{self.fids[i]} safety filter released", level="DEBUG"))
            for i in np.nonzero(fallback & ~self._prev_fallback)[0]:
                rec.log("events", rr.TextLog(f"t={t:.1f}s F{self.fids[i]} QP fallback (brake)", level="WARN"))
            for i, j in zip(*np.nonzero(new)):
                rec.log("events", rr.TextLog(f"t={t:.1f}s F{self.fids[i]} VIOLATES {self.names[j]}: s={s[i, j]:.3g}",
                                             level="ERROR"))
            if new.size:
                self._violated |= new
        self._prev_active, self._prev_fallback = active, fallback
