"""The run's observability sinks in a child process of their own.

Why: a Rerun or MCAP logging *thread* in the control process cost that process's control
thread about a quarter more CPU (in-process paper run, 100 s simulated: 17.7 s of
main-thread CPU with the threaded Rerun sink against 13.5-14.1 s with the same sink inline or
none): every GIL hand-off between the loop and a thread that calls into pyarrow and Rerun's
native code many times per frame forces a switch of the loop.  In a child process the loop
pays one pickle and one non-blocking ``send`` per recorded frame (~35 us, 2.3 KB for the
paper scenario) and the logging runs on the other core.

The wire: one ``AF_UNIX``/``SOCK_SEQPACKET`` socket pair (datagrams, so a non-blocking send
is all or nothing: a frame the child cannot take now is dropped and counted, never half
sent, and the loop never blocks).  The first packet is the configuration (msgpack: the
scenario and :func:`corral.viz.open_sink`'s arguments), then one pickled frame per packet
(pickle between a process and the child it started over a private socket pair), then
``STOP``; the child answers with its sinks' counters (JSON) and exits.  If the parent dies
(a SIGKILL), the child reads end-of-file and closes its sinks all the same: what was
recorded is kept (``run.rrd``, ``recording.mcap``, ``observability.json``).

    python -c "$_CHILD" --fd N      # what ProcessSink starts (not by hand)
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import pickle
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import msgspec

from wire.scenario import Scenario

from .composite import local_sinks
from .layout import recording_id_for

__all__ = ["ProcessSink", "serve"]

log = logging.getLogger("corral.viz")

_STOP = b"STOP"
#: the child's command (-c, not -m: the package imports this module, runpy would warn on re-running it)
_CHILD = "import sys; from corral.viz.process_sink import main; sys.exit(main())"
#: the send buffer asked for (the kernel caps it at net.core.wmem_max, 208 KB by default: ~90 frames)
_SNDBUF_BYTES = 4 << 20
#: largest packet the child reads (a frame of a 200-follower scenario is ~45 KB)
_RECV_BYTES = 8 << 20


class _Config(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    scenario: bytes  # msgpack of the Scenario struct
    out_dir: str
    viewer: str
    url: str | None
    recording_id: str | None
    rerun: bool
    mcap: bool
    log_level: str


class ProcessSink:
    """:func:`corral.viz.open_sink`'s sinks, run by a child process; ``frame`` never blocks.

    Parameters are those of :func:`corral.viz.open_sink`.  ``close_timeout_s``: how long
    :meth:`close` waits for the child to close its sinks (a viewer that went away can hold
    Rerun's flush); past it the child is terminated and the frames it had are what was written.
    """

    def __init__(self, sc: Scenario, out_dir: Path, viewer: str = "none", url: str | None = None, *,
                 recording_id: str | None = None, rerun: bool = True, mcap: bool = True,
                 close_timeout_s: float = 60.0) -> None:
        self.out_dir = Path(out_dir)
        self.close_timeout_s = close_timeout_s
        self.frames_in = self.sent = self.dropped = 0
        self.child_stats: dict[str, Any] = {}
        self._closed = False
        parent, child = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            parent.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, _SNDBUF_BYTES)
        except OSError:  # the kernel's default then
            pass
        self._sock = parent
        level = logging.getLevelName(logging.getLogger().getEffectiveLevel())
        conf = _Config(msgspec.msgpack.encode(sc), str(self.out_dir), viewer, url, recording_id, rerun, mcap,
                       str(level))
        # a process of its own (not multiprocessing's fork: the parent may already hold Zenoh's threads)
        self._proc = subprocess.Popen([sys.executable, "-c", _CHILD, "--fd", str(child.fileno())],
                                      pass_fds=(child.fileno(),))
        child.close()
        parent.sendall(msgspec.msgpack.encode(conf))  # blocking: the first packet always fits
        parent.setblocking(False)

    # ------------------------------------------------------------------ the loop's side
    def frame(self, frame: dict) -> None:
        """Send one recorded frame to the child, or drop it (counted) if the child is behind."""
        self.frames_in += 1
        if self._closed:
            return
        try:
            self._sock.send(pickle.dumps(frame, protocol=5))
            self.sent += 1
        except BlockingIOError:
            self.dropped += 1
        except OSError as exc:  # the child died (EPIPE) or a frame larger than the buffer (EMSGSIZE)
            self.dropped += 1
            if self.dropped == 1:
                log.warning("sink process: frame not sent (%s)", exc)

    def close(self) -> None:
        """Stop the child after it has logged every frame sent; write the parent's counters too."""
        if self._closed:
            return
        self._closed = True
        deadline = time.monotonic() + self.close_timeout_s
        self._sock.setblocking(True)
        try:
            self._sock.settimeout(max(0.1, deadline - time.monotonic()))
            self._sock.sendall(_STOP)
            reply = self._sock.recv(_RECV_BYTES)
            self.child_stats = json.loads(reply) if reply else {}
        except (OSError, ValueError) as exc:
            log.warning("sink process: no closing reply (%s)", exc)
        finally:
            self._sock.close()
        try:
            self._proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:  # SIGKILL: it leaves SIGTERM to its parent, which is this process
            log.warning("sink process: still closing after %.0f s: killed", self.close_timeout_s)
            self._proc.kill()
            self._proc.wait(timeout=10)
        if self.dropped:
            log.warning("sink process: %d of %d frames dropped (the sink process was behind)", self.dropped,
                        self.frames_in)
        self._write_stats()

    def stats(self) -> dict[str, Any]:
        """The child's sink counters and this side's (frames handed over, dropped before the child)."""
        return {**self.child_stats, "process": {"frames_in": self.frames_in, "sent": self.sent,
                                                "dropped": self.dropped, "exit": self._proc.returncode}}

    def _write_stats(self) -> None:
        path = self.out_dir / "observability.json"
        if not self.child_stats:  # no reply (the child failed or was killed): keep what it wrote itself
            try:
                self.child_stats = json.loads(path.read_text())
            except (OSError, ValueError):
                pass
        try:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(self.stats(), indent=2, sort_keys=True, default=str))
        except OSError as exc:
            log.warning("sink process: %s not written (%s)", path, exc)


# ---------------------------------------------------------------------- the child's side
def serve(sock: socket.socket) -> int:
    """Read the configuration, log frames until ``STOP`` or end-of-file, close, reply; exit status."""
    first = sock.recv(_RECV_BYTES)
    if not first:
        return 1
    conf = msgspec.msgpack.decode(first, type=_Config)
    logging.basicConfig(level=conf.log_level, format="%(asctime)s %(levelname)s sink %(name)s: %(message)s")
    sc = msgspec.msgpack.decode(conf.scenario, type=Scenario)
    out_dir = Path(conf.out_dir)
    sink = local_sinks(sc, out_dir, conf.viewer, conf.url, conf.recording_id or recording_id_for(out_dir),
                       rerun=conf.rerun, mcap=conf.mcap, threaded=False)
    stopped = False
    buf = bytearray(_RECV_BYTES)  # one buffer: recv(n) would allocate n bytes per packet
    view = memoryview(buf)
    try:
        while True:
            n = sock.recv_into(buf)
            if n == 0:  # the parent is gone: keep what was recorded
                log.warning("sink process: the run's process went away; closing the recording")
                break
            if view[:n] == _STOP:
                stopped = True
                break
            sink.frame(pickle.loads(view[:n]))
    finally:
        sink.close()
    if stopped:
        try:
            sock.sendall(json.dumps(sink.stats(), default=str).encode())
        except OSError:
            pass
    return 0


def _parent_decides(signum: int, frame: object) -> None:
    log.debug("sink process: %s left to the parent (it sends STOP or goes away)", signal.Signals(signum).name)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="corral sink process")
    p.add_argument("--fd", type=int, required=True, help="the socket (SOCK_SEQPACKET) its parent passed")
    args = p.parse_args(argv)
    # the parent stops it (STOP, or end-of-file when it dies): a Ctrl-C or the launcher's SIGTERM to the
    # process group must not cut the recording short while the parent, which got them too, closes it.
    # A handler, not SIG_IGN: an ignored signal stays ignored across exec, in the viewer it may spawn
    signal.signal(signal.SIGINT, _parent_decides)
    signal.signal(signal.SIGTERM, _parent_decides)
    try:
        os.nice(5)  # below the control loops: the sink is an observer
    except OSError:
        pass
    sock = socket.socket(fileno=args.fd)
    return serve(sock)

