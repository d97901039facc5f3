"""A non-blocking MCAP recorder: bounded queue in front, one writer thread behind.

Producers (the control loop's frame hook, a Zenoh subscriber callback) call
:meth:`McapRecorder.publish` or :meth:`McapRecorder.submit`; both only do a
``put_nowait`` on a bounded queue.  When the queue is full (the disk is slower
than the producers) the item is dropped and counted -- the producer never waits.

The writer thread owns the :class:`mcap.writer.Writer`: it encodes payloads
that are not bytes yet (JSON via msgspec; bytes are written unchanged), registers
channels declared with :meth:`add_channel` (one channel per key, a JSON schema
each, message encoding ``json`` or, for the bus recorder's wire bytes,
``msgpack``) and closes a chunk at least every
``flush_interval_s`` seconds, so a process killed with SIGKILL leaves a file
readable up to its last complete chunk (see :mod:`corral.record.recover`).

Log time is the simulation time in ns; publish time is the wall-clock send time
in ns (given by the producer, default: the time of the ``publish`` call).
"""

from __future__ import annotations

import contextlib
import json
import logging
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Callable, Iterable

import msgspec
import numpy as np
from mcap.writer import CompressionType, Writer

__all__ = ["McapRecorder", "RecorderStats", "enc_hook", "json_schema", "Msg"]

log = logging.getLogger("corral.record")

#: (topic, payload, log_time_ns, publish_time_ns); payload is bytes (already encoded) or a JSON-able object
Msg = tuple[str, Any, int, int]

_STOP = object()


def enc_hook(obj: Any) -> Any:
    """msgspec encoding hook: numpy arrays and scalars become lists and Python numbers."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise NotImplementedError(f"cannot encode {type(obj).__name__}")


def json_schema(typ: type) -> dict:
    """The JSON schema of a msgspec struct with the struct itself at the root.

    ``msgspec.json.schema`` returns ``{"$ref": ..., "$defs": ...}``; viewers (Foxglove)
    want the message's object schema at the top, with nested types kept in ``$defs``.
    """
    s = msgspec.json.schema(typ)
    ref = s.get("$ref")
    if not ref:
        return s
    name = ref.rsplit("/", 1)[-1]
    defs = dict(s.get("$defs", {}))
    root = dict(defs.pop(name))
    if defs:
        root["$defs"] = defs
    return root


@dataclass
class RecorderStats:
    """Counters of a recorder (messages, not queue items)."""

    published: int = 0
    written: int = 0
    dropped: int = 0
    errors: int = 0
    unknown_topic: int = 0
    bytes: int = 0
    flushes: int = 0
    disk_dropped: int = 0  # messages dropped after the file refused a write (ENOSPC, EIO): never a stall

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


class McapRecorder:
    """Write messages to an MCAP file from a background thread.

    Parameters
    ----------
    path : Path or str
        Output file (``DIR/recording.mcap``).
    queue_size : int
        Queue items (messages or batches) held before producers start dropping.
    chunk_size : int
        Uncompressed bytes per chunk before it is closed.
    compression : {"zstd", "lz4", "none"}
    flush_interval_s : float
        Close the open chunk at least this often (bounds the loss on SIGKILL).
    stream : file-like or None
        Write here instead of opening ``path`` (tests use a slow stream).
    profile : str
        MCAP profile string of the header.
    poll_s : float
        The writer thread wakes this often and writes everything queued (no wake-up per message).
    """

    def __init__(
        self,
        path: Path | str,
        *,
        queue_size: int = 4096,
        chunk_size: int = 256 * 1024,
        compression: str = "zstd",
        flush_interval_s: float = 1.0,
        stream: IO[bytes] | None = None,
        profile: str = "",
        poll_s: float = 0.1,
    ) -> None:
        self.path = Path(path)
        self.stats = RecorderStats()
        self._q: queue.Queue = queue.Queue(maxsize=queue_size)
        self._lock = threading.Lock()
        self._count_lock = threading.Lock()
        self._pending: list[tuple[str, str, bytes, dict[str, str], str]] = []
        self._topics: set[str] = set()
        self._channel_ids: dict[str, int] = {}
        self._schema_ids: dict[tuple[str, bytes], int] = {}
        self._metadata: list[tuple[str, dict[str, str] | Callable[[], dict]]] = []
        self._flush_interval = float(flush_interval_s)
        self._poll = min(float(poll_s), self._flush_interval)
        self._wake = threading.Event()
        self._own_stream = stream is None
        if stream is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            stream = open(self.path, "wb")  # noqa: SIM115 - closed by the writer thread
        self._stream = stream
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
        self._writer = Writer(stream, chunk_size=chunk_size, compression=comp)
        self._writer.start(profile=profile, library="corral")
        self._closed = False
        #: the write error that ended this file (ENOSPC...): the file stays readable to its last whole chunk
        self.failed: OSError | None = None
        self._unflushed = 0  # messages in the open chunk (lost if its write fails)
        self.on_failure: Callable[[OSError], None] | None = None
        self._thread = threading.Thread(target=self._run, name="corral-mcap", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ producers
    def add_channel(self, topic: str, schema_name: str, schema: dict | bytes, metadata: dict[str, str] | None = None,
                    message_encoding: str = "json") -> None:
        """Declare ``topic`` with a JSON schema (idempotent; safe from any thread).

        Parameters
        ----------
        topic : str
            The key, e.g. ``corral/run1/agent/3/state``.
        schema_name : str
        schema : dict or bytes
            A JSON schema (dict) or its encoded bytes.
        metadata : dict or None
            Channel metadata.
        message_encoding : {"json", "msgpack"}
            How the channel's payloads are encoded (MCAP well-known message encodings);
            ``msgpack`` payloads must be given as bytes.  The schema (``jsonschema``)
            describes both: a msgspec struct has the same shape in JSON and msgpack.
        """
        data = schema if isinstance(schema, bytes) else json.dumps(schema, sort_keys=True).encode()
        with self._lock:
            if topic in self._topics:
                return
            self._topics.add(topic)
            self._pending.append((topic, schema_name, data, dict(metadata or {}), message_encoding))

    def has_channel(self, topic: str) -> bool:
        """Whether ``topic`` was declared."""
        with self._lock:
            return topic in self._topics

    def add_metadata(self, name: str, data: dict | Callable[[], dict]) -> None:
        """A metadata record, written by the writer thread before the file is finished.

        ``data`` may be a callable: it is called on the writer thread after the last
        message was written (for counters that the writer thread itself keeps).
        """
        with self._lock:
            self._metadata.append((name, data if callable(data) else {str(k): str(v) for k, v in data.items()}))

    def publish(self, topic: str, payload: Any, log_time_ns: int, publish_time_ns: int | None = None) -> bool:
        """Queue one message; returns False (and counts a drop) when the queue is full."""
        pub = time.time_ns() if publish_time_ns is None else int(publish_time_ns)
        return self._put([(topic, payload, int(log_time_ns), pub)], 1)

    def submit(self, producer: Callable[[], Iterable[Msg]], count: int) -> bool:
        """Queue a batch produced lazily on the writer thread (``count`` messages).

        The producer runs on the writer thread, so the caller only pays for the put.
        """
        return self._put(producer, count)

    def _put(self, item: Any, count: int) -> bool:
        # producers may be several threads (Zenoh callbacks): the counters stay exact
        with self._count_lock:
            self.stats.published += count
            if self._closed:
                self.stats.dropped += count
                return False
            try:
                self._q.put_nowait((item, count))
                return True
            except queue.Full:
                self.stats.dropped += count
                return False

    def close(self, timeout: float = 30.0) -> RecorderStats:
        """Drain the queue, write the summary and close the file.

        Parameters
        ----------
        timeout : float
            Seconds to wait for the writer thread.

        Returns
        -------
        RecorderStats
        """
        if self._closed:
            return self.stats
        self._closed = True
        self._q.put(_STOP)
        self._wake.set()
        self._thread.join(timeout)
        if self._thread.is_alive():
            log.error("mcap: writer thread did not finish within %.0f s", timeout)
        if self.stats.dropped:
            log.warning("mcap: %d of %d messages dropped (disk slower than the bus)",
                        self.stats.dropped, self.stats.published)
        log.info("mcap: %d messages, %d bytes -> %s", self.stats.written, self.stats.bytes, self.path)
        return self.stats

    # ------------------------------------------------------------------ writer thread
    def _register_pending(self) -> None:
        with self._lock:
            pending, self._pending = self._pending, []
        for topic, name, data, meta, encoding in pending:
            key = (name, data)
            sid = self._schema_ids.get(key)
            if sid is None:
                sid = self._writer.register_schema(name=name, encoding="jsonschema", data=data)
                self._schema_ids[key] = sid
            self._channel_ids[topic] = self._writer.register_channel(
                topic=topic, message_encoding=encoding, schema_id=sid, metadata=meta)

    def _fail(self, exc: OSError, count: int) -> None:
        self.failed = exc
        # the messages of the chunk that could not be written are lost with it
        self.stats.written -= self._unflushed
        self.stats.disk_dropped += count + self._unflushed
        self._unflushed = 0
        log.error("mcap: %s refused a write (%s); dropping what follows, the file is readable to its last "
                  "complete chunk", self.path, exc)
        if self.on_failure is not None:
            self.on_failure(exc)

    def _write(self, msgs: Iterable[Msg]) -> None:
        for topic, payload, log_ns, pub_ns in msgs:
            cid = self._channel_ids.get(topic)
            if cid is None:
                self._register_pending()
                cid = self._channel_ids.get(topic)
                if cid is None:
                    self.stats.unknown_topic += 1
                    continue
            data = payload if isinstance(payload, (bytes, bytearray, memoryview)) else msgspec.json.encode(
                payload, enc_hook=enc_hook)
            self._writer.add_message(channel_id=cid, log_time=log_ns, data=bytes(data), publish_time=pub_ns)
            self.stats.written += 1
            self._unflushed += 1
            self.stats.bytes += len(data)

    def _run(self) -> None:
        """Wake every ``poll_s``, write everything queued since, close a chunk every flush interval."""
        last_flush = time.monotonic()
        done = False
        while not done:
            self._wake.wait(self._poll)
            while True:
                try:
                    item = self._q.get_nowait()
                except queue.Empty:
                    break
                if item is _STOP:
                    done = True
                    break
                body, count = item
                if self.failed is not None:  # the disk refused: drop and count, keep draining (never stall)
                    self.stats.disk_dropped += count
                    continue
                try:
                    self._register_pending()
                    self._write(body() if callable(body) else body)
                except OSError as exc:
                    self._fail(exc, count)
                except Exception:
                    self.stats.errors += count
                    log.exception("mcap: writing a batch of %d messages failed", count)
            now = time.monotonic()
            if not done and now - last_flush >= self._flush_interval and self.failed is None:
                try:
                    self._writer.flush()  # closes the chunk in progress: readable after a SIGKILL
                    self.stats.flushes += 1
                    self._unflushed = 0
                except OSError as exc:
                    self._fail(exc, 0)
                last_flush = now
        if self.failed is not None:  # no summary can be written: the file ends after its last whole chunk
            with contextlib.suppress(OSError):
                self._stream.close() if self._own_stream else None
            return
        self._register_pending()
        with self._lock:
            metadata, self._metadata = self._metadata, []
        for name, data in metadata:
            if callable(data):
                try:
                    data = {str(k): str(v) for k, v in data().items()}
                except Exception:
                    log.exception("mcap: metadata %s could not be built", name)
                    continue
            self._writer.add_metadata(name, data)
        self._writer.add_metadata("corral.recorder", {k: str(v) for k, v in self.stats.as_dict().items()})
        self._writer.finish()
        if self._own_stream:
            self._stream.close()
        else:
            self._stream.flush()
