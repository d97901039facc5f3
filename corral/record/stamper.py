"""What the bus recorder reads of each wire message, and the decimation of high-rate keys.

:class:`WireStamper` turns one payload into the record the MCAP file gets -- the bytes
unchanged, the log time (the simulation time: ``TickMsg.t_s``, else ``hdr.seq * dt``) and the
publish time (the sender's ``hdr.t_send``) -- reading the header only (:class:`WirePeek`:
msgspec skips the vectors without building them).  Decimation (:func:`parse_decimate`) keeps,
on the matching keys, the messages whose ``hdr.seq`` is a multiple of N, aligned across keys.
Pure: no bus, no file (:mod:`corral.record.bus_recorder` is the node).
"""

from __future__ import annotations

import math
import threading
from typing import Sequence

import msgspec

from wire.keys import key_matches
from wire.messages import Header

from .bus_reader import wire_type_for_key
from .mcap_recorder import Msg

__all__ = ["WirePeek", "WireStamper", "parse_decimate", "DEFAULT_DECIMATE", "RECORD_MAX_BYTES"]

#: size limit of one recorded payload (end-of-run reports of long runs carry every delay sample)
RECORD_MAX_BYTES = 256 << 20

#: The recorder's default decimation: the agents' and leaders' state messages at every
#: 10th tick (the replay cadence; the world's tick carries the followers' true q, dq at
#: every recorded tick), commands and world ticks at every 2nd.  Estimated 900 s paper
#: run over Zenoh: ~49 MB instead of ~117 MB for every message (docs/observability.md).
DEFAULT_DECIMATE: tuple[str, ...] = ("agent/*/state=10", "leader/*/state=10", "agent/*/cmd=2", "world/tick=2")

class WirePeek(msgspec.Struct):
    """What the recorder reads of a wire message: the tag, the header, and the two fields
    it needs (every other field is skipped by the decoder, not built)."""

    kind: str
    hdr: Header
    t_s: float = 0.0
    what: str = ""


def parse_decimate(rules: Sequence[str]) -> list[tuple[str, int]]:
    """``["agent/*/state=10", ...]`` -> ``[("agent/*/state", 10), ...]`` (ValueError on bad input).

    Each item may hold several comma-separated rules; ``none`` (alone) means no decimation.
    """
    out: list[tuple[str, int]] = []
    items = [r.strip() for rule in rules for r in rule.split(",") if r.strip()]
    if items == ["none"]:
        return out
    for item in items:
        expr, sep, n = item.rpartition("=")
        if not sep or not expr or not n.strip().isdigit() or int(n) < 1:
            raise ValueError(f"--decimate {item!r}: expected KEY=N with a key expression and an integer N >= 1")
        out.append((expr.strip().strip("/"), int(n)))
    return out


class WireStamper:
    """The recorder's work on one payload, without I/O: which channel, whether to keep it, its times.

    Parameters
    ----------
    run_id : str
    dt : float
        Control period (log time of tick-stamped messages = seq * dt).
    decimate : sequence of (key expression, N)
        Keep only every N-th tick (``hdr.seq % N == 0``) on the matching keys (relative
        to ``corral/<run>/``; the first matching rule wins).

    Attributes
    ----------
    codec : wire.codec.Codec
        Its counters (``rejected_*``, ``accepted``); the stamper only reads headers.
    decimated : dict
        Messages skipped per rule (``"KEY=N"``).
    other_kind : int
        Messages of a kind not carried on their key (the handshake's probes).
    stop_seen : threading.Event
        Set by a ``ctl`` stop or abort.
    """

    def __init__(self, run_id: str, dt: float, decimate: Sequence[tuple[str, int]] = ()) -> None:
        from wire.codec import Codec

        self.run_id = run_id
        self.dt = float(dt)
        self.prefix = f"corral/{run_id}/"
        self.codec = Codec(max_bytes=RECORD_MAX_BYTES)
        self._peek = msgspec.msgpack.Decoder(WirePeek)
        self.decimate = [(str(e), int(n)) for e, n in decimate]
        self.decimated = {f"{e}={n}": 0 for e, n in self.decimate}
        self.other_kind = 0
        self.stop_seen = threading.Event()

    def route(self, key: str) -> tuple[type, str, int, str] | None:
        """(wire type, its kind tag, decimation N, rule) of ``key``; None: not recorded."""
        typ = wire_type_for_key(key)
        if typ is None:
            return None
        rel = key[len(self.prefix):] if key.startswith(self.prefix) else key
        for expr, every in self.decimate:
            if key_matches(expr, rel):
                return typ, typ.__struct_config__.tag, every, f"{expr}={every}"
        return typ, typ.__struct_config__.tag, 1, ""

    def stamp(self, key: str, route: tuple[type, str, int, str], data: bytes) -> list[Msg]:
        """``[(key, data, log_ns, publish_ns)]`` with ``data`` unchanged, or ``[]`` (rejected, other kind,
        decimated: counted).  Reads the header only."""
        codec = self.codec
        if len(data) > codec.max_bytes:
            codec.reject("oversize", key)
            return []
        try:
            head = self._peek.decode(data)
        except msgspec.ValidationError:
            codec.reject("schema", key)
            return []
        except msgspec.DecodeError:
            codec.reject("malformed", key)
            return []
        _typ, kind, n, rule = route
        if head.kind != kind:  # e.g. the handshake's ctl probes on the cmd keys: not part of the record
            self.other_kind += 1
            return []
        hdr = head.hdr
        if not (math.isfinite(hdr.t_send) and math.isfinite(head.t_s)):
            codec.reject("nonfinite", key)
            return []
        codec.accepted += 1
        if kind == "ctl" and head.what in ("stop", "abort"):
            self.stop_seen.set()
        if n > 1 and hdr.seq % n:
            self.decimated[rule] += 1
            return []
        log_ns = int(round((head.t_s if kind == "tick" else hdr.seq * self.dt) * 1e9))
        return [(key, data, max(log_ns, 0), max(int(hdr.t_send * 1e9), 0))]

    def metadata(self) -> dict[str, str]:
        """The ``corral.bus`` metadata record: format, decimation and what it skipped, the counters."""
        out = {"run": self.run_id, "dt": repr(self.dt), "message_encoding": "msgpack",
               "decimate": ",".join(f"{e}={n}" for e, n in self.decimate) or "none"}
        out.update({f"decimated[{rule}]": str(k) for rule, k in self.decimated.items()})
        out.update({k: str(v) for k, v in self.codec.counts().items()})
        out["skipped_other_kind"] = str(self.other_kind)
        return out
