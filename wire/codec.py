"""The one place where bytes become messages (and messages become bytes).

msgpack via msgspec: float64 values round-trip bit for bit.  Decoding rejects,
and counts per reason, everything that is not a well-formed message of the
expected kind:

``oversize``   payload above the size limit (checked before parsing);
``malformed``  not msgpack at all;
``schema``     msgpack, but not one of the message types (wrong field, wrong type);
``kind``       a valid message of a kind not expected on this key;
``nonfinite``  NaN or infinity in any float;
``shape``      vectors of the wrong length (reported by the node via :meth:`Codec.reject`);
``sender``     a header sender (or agent id) that is not the owner of the key it came on (the node checks
               what the router's access control cannot: the payload, ``docs/security.md``).
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from typing import Any, Callable, TypeVar

import msgspec

from .messages import CmdMsg, CtlMsg, Header, Message, ReportMsg, StateMsg, TickMsg

__all__ = ["Codec", "MAX_PAYLOAD_BYTES", "REJECT_REASONS", "encode", "header"]

log = logging.getLogger("wire.codec")

#: default size limit of an inbound payload (a tick of 100 followers is ~20 kB)
MAX_PAYLOAD_BYTES = 1 << 20
REJECT_REASONS = ("oversize", "malformed", "schema", "kind", "nonfinite", "shape", "sender", "incarnation")

M = TypeVar("M")

_encoder = msgspec.msgpack.Encoder()
_isfinite = math.isfinite


def encode(msg: Message) -> bytes:
    """msgpack bytes of ``msg``."""
    return _encoder.encode(msg)


def header(sender: str, incarnation: int, seq: int, t_send: float) -> Header:
    return Header(sender, incarnation, seq, t_send)


def _flat_ok_ref(values: list[float]) -> bool:
    """Every value finite, one by one (the reference :func:`_flat_ok` is checked against)."""
    return all(map(_isfinite, values))


def _rows_ok_ref(rows: list[list[float]]) -> bool:
    return all(all(map(_isfinite, row)) for row in rows)


def _flat_ok(values: list[float]) -> bool:
    """Every value finite.  A sum of finite floats is never NaN and is infinite only by overflow, while a
    NaN or an infinity makes the sum NaN or infinite: a finite sum proves every value finite in one C loop
    (a tick's rows: 3x faster than a check per value); only a non-finite sum is looked at value by value."""
    return _isfinite(sum(values)) or all(map(_isfinite, values))


def _rows_ok(rows: list[list[float]]) -> bool:
    return _isfinite(sum(map(sum, rows))) or all(all(map(_isfinite, row)) for row in rows)


def _any_ok(x: Any) -> bool:
    if isinstance(x, float):
        return _isfinite(x)
    if isinstance(x, dict):
        return all(_any_ok(v) for v in x.values())
    if isinstance(x, (list, tuple)):
        return all(_any_ok(v) for v in x)
    return True


def _finite(msg: Message) -> bool:
    if not _isfinite(msg.hdr.t_send):
        return False
    if isinstance(msg, StateMsg):
        return _flat_ok(msg.q) and _flat_ok(msg.dq) and _flat_ok(msg.v)
    if isinstance(msg, CmdMsg):
        return _flat_ok(msg.tau) and _flat_ok(msg.s)
    if isinstance(msg, TickMsg):
        return (
            _isfinite(msg.t_s) and _isfinite(msg.slip_s) and _rows_ok(msg.q) and _rows_ok(msg.dq)
            and _rows_ok(msg.ob_p) and _rows_ok(msg.ob_v) and _rows_ok(msg.ob_a) and _rows_ok(msg.tau_held)
        )
    if isinstance(msg, CtlMsg):
        return _isfinite(msg.t0_wall)
    if isinstance(msg, ReportMsg):
        return _any_ok(msg.stats) and _flat_ok(msg.state_vector) and _rows_ok(msg.final_q) and _rows_ok(msg.final_dq) \
            and _rows_ok(msg.delays) and _any_ok(msg.body)
    return True


class Codec:
    """Decoder with rejection counters (one per process; not thread-safe by design:
    decode on the node's main thread).

    Parameters
    ----------
    max_bytes : int
        Size limit of one payload.
    """

    def __init__(self, max_bytes: int = MAX_PAYLOAD_BYTES) -> None:
        self.max_bytes = int(max_bytes)
        self._decoder = msgspec.msgpack.Decoder(Message)
        self.rejected: Counter[str] = Counter()
        self.accepted = 0
        self._warned: set[str] = set()
        #: called with the reason of every rejection (a node counts them per tick: ``corral soak``)
        self.on_reject: Callable[[str], None] | None = None

    def reject(self, reason: str, where: str = "") -> None:
        """Count a rejection (the node calls this for checks only it can make, e.g. ``shape``)."""
        self.rejected[reason] += 1
        if self.on_reject is not None:
            self.on_reject(reason)
        if reason not in self._warned:  # log the first of each reason, count the rest
            self._warned.add(reason)
            log.warning("rejected a message (%s) on %s; further ones are only counted", reason, where or "?")

    def decode(self, data: bytes | bytearray | memoryview, expect: type[M] | tuple[type, ...] | None = None,
               where: str = "") -> M | None:
        """The message in ``data``, or None (counted) when it is rejected.

        ``expect`` restricts the accepted kinds (a type or a tuple of types).
        """
        if len(data) > self.max_bytes:
            self.reject("oversize", where)
            return None
        try:
            msg = self._decoder.decode(data)
        except msgspec.ValidationError:
            self.reject("schema", where)
            return None
        except msgspec.DecodeError:
            self.reject("malformed", where)
            return None
        if expect is not None and not isinstance(msg, expect):
            self.reject("kind", where)
            return None
        if not _finite(msg):
            self.reject("nonfinite", where)
            return None
        self.accepted += 1
        return msg  # type: ignore[return-value]

    @property
    def total_rejected(self) -> int:
        return sum(self.rejected.values())

    def counts(self) -> dict[str, int]:
        """Rejections per reason (every reason listed) plus ``accepted``."""
        out = {f"rejected_{r}": int(self.rejected.get(r, 0)) for r in REJECT_REASONS}
        out["accepted"] = self.accepted
        return out
