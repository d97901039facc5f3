"""Read MCAP files that may have been cut off (SIGKILL, full disk, power loss).

A complete file is read through its summary section.  A truncated one has no
footer: :func:`read_mcap` then streams the records from the start and stops at
the first record it cannot read completely, so every message of every complete
chunk is returned and nothing of the torn one.  :func:`repair` writes the
recovered records into a new, complete file (with summary and indexes).
"""

from __future__ import annotations

import logging
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import Writer

__all__ = ["Recovered", "read_mcap", "repair"]

log = logging.getLogger("corral.record")


@dataclass
class Recovered:
    """What could be read back from an MCAP file.

    Attributes
    ----------
    schemas : dict
        Schema id -> :class:`mcap.records.Schema`.
    channels : dict
        Channel id -> :class:`mcap.records.Channel`.
    messages : list
        :class:`mcap.records.Message` in file order.
    metadata : dict
        Metadata name -> dict.
    complete : bool
        True when the footer was reached (the file was finished properly).
    error : str or None
        Why reading stopped early.
    """

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    complete: bool = False
    error: str | None = None

    def topic_of(self, msg: Message) -> str:
        """The topic of ``msg``."""
        return self.channels[msg.channel_id].topic

    def counts(self) -> Counter[str]:
        """Messages per topic."""
        return Counter(self.channels[m.channel_id].topic for m in self.messages)


def read_mcap(path: Path | str, validate_crcs: bool = True) -> Recovered:
    """Every readable record of ``path``, tolerating a missing summary and footer.

    Parameters
    ----------
    path : Path or str
    validate_crcs : bool
        Check chunk CRCs (a torn chunk whose length survived is then rejected too).

    Returns
    -------
    Recovered
    """
    out = Recovered()
    with open(path, "rb") as f:
        reader = StreamReader(f, validate_crcs=validate_crcs, record_size_limit=1 << 31)
        try:
            for rec in reader.records:
                if isinstance(rec, Message):
                    out.messages.append(rec)
                elif isinstance(rec, Channel):
                    out.channels.setdefault(rec.id, rec)
                elif isinstance(rec, Schema):
                    out.schemas.setdefault(rec.id, rec)
                elif isinstance(rec, Metadata):
                    out.metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Footer):
                    out.complete = True
        except Exception as exc:  # EndOfFile, CRC mismatch, short read inside a record
            out.error = f"{type(exc).__name__}: {exc}"
    if not out.complete:
        log.warning("mcap: %s is incomplete (%s); recovered %d messages on %d channels",
                    path, out.error or "no footer", len(out.messages), len(out.channels))
    return out


def repair(src: Path | str, dst: Path | str) -> Recovered:
    """Write the readable part of ``src`` as a complete MCAP file ``dst``.

    Parameters
    ----------
    src, dst : Path or str

    Returns
    -------
    Recovered
        What was read from ``src``.
    """
    rec = read_mcap(src)
    with open(dst, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="corral-repair")
        sid_map: dict[int, int] = {}
        for sid, s in rec.schemas.items():
            sid_map[sid] = w.register_schema(name=s.name, encoding=s.encoding, data=s.data)
        cid_map: dict[int, int] = {}
        for cid, c in rec.channels.items():
            cid_map[cid] = w.register_channel(topic=c.topic, message_encoding=c.message_encoding,
                                              schema_id=sid_map.get(c.schema_id, 0), metadata=dict(c.metadata))
        for m in rec.messages:
            if m.channel_id in cid_map:
                w.add_message(channel_id=cid_map[m.channel_id], log_time=m.log_time, data=m.data,
                              publish_time=m.publish_time, sequence=m.sequence)
        for name, data in rec.metadata.items():
            w.add_metadata(name, data)
        w.add_metadata("corral.repair", {"source": str(src), "complete": str(rec.complete),
                                         "error": rec.error or ""})
        w.finish()
    return rec
