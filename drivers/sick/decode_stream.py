"""Decode a whole captured byte stream of any SICK protocol into JSON-ready records (for `atlascar2 decode`).

    decoder = StreamDecoder("cola-b")
    for record in decoder.feed(chunk, time_s):   # dicts: one per telegram or per error
        ...
    decoder.finish(); decoder.summary()

Errors never stop the stream: each becomes a record with `error` and `error_type` and the next telegram is
decoded as usual.
"""

from __future__ import annotations

from collections import Counter
from typing import Any

from daemon.core.limits import MAX_RANGE_LIMIT_M
from drivers.sick.drain import decoded_frames
from drivers.sick.errors import ProtocolError
from drivers.sick.lms.framing import Framing

COLA_B_MARKER = b"\x02\x02\x02\x02"
LDMRS_MAGIC = b"\xaf\xfe\xc0\xc2"


def detect_protocol(head: bytes) -> str | None:
    """The protocol whose start marker comes first in `head`, or None."""
    candidates = []
    for protocol, marker in (("ldmrs", LDMRS_MAGIC), ("cola-b", COLA_B_MARKER), ("cola-a", b"\x02s")):
        index = head.find(marker)
        if index >= 0:
            candidates.append((index, protocol))
    if not candidates:
        return None
    # A CoLa-B marker also starts with STX: prefer CoLa-B when both begin at the same place.
    candidates.sort(key=lambda c: (c[0], c[1] != "cola-b"))
    return candidates[0][1]


class StreamDecoder:
    """Frames and decodes one protocol's stream; `protocol` is `cola-a`, `cola-b` or `ldmrs`."""

    def __init__(self, protocol: str, *, values: bool = True, min_range_m: float | None = None,
                 max_range_m: float | None = None) -> None:
        if protocol not in ("cola-a", "cola-b", "ldmrs"):
            raise ValueError(f"unknown protocol {protocol!r}")
        self.protocol = protocol
        self.values = values
        self.index = 0
        self.types: Counter[str] = Counter()
        self.errors: Counter[str] = Counter()
        self.first_errors: list[str] = []
        self._range: dict[str, float] = {}
        for name, value in (("min_range_m", min_range_m), ("max_range_m", max_range_m)):
            if value is not None and not 0.0 <= value <= MAX_RANGE_LIMIT_M:
                raise ValueError(f"{name} must be finite metres within [0, {MAX_RANGE_LIMIT_M:g}], got {value}")
        if min_range_m is not None:
            self._range["min_range_m"] = min_range_m
        if max_range_m is not None:
            self._range["max_range_m"] = max_range_m
        if protocol == "ldmrs":
            from drivers.sick.ldmrs.codec import LdmrsFramer

            self._framer: Any = LdmrsFramer()
        else:
            from drivers.sick.lms.framing import make_framer

            self._framer = make_framer(protocol)  # type: ignore[arg-type]  # protocol is a CoLa framing here (checked)
        self._skipped_seen = 0

    @property
    def skipped_bytes(self) -> int:
        if self.protocol == "ldmrs":
            return int(self._framer.garbage_bytes + self._framer.dropped_bytes)
        return int(self._framer.skipped)

    def feed(self, data: bytes, time_s: float | None = None) -> list[dict[str, Any]]:
        self._framer.feed(data)
        records = []
        for _, record in decoded_frames(self._framer, self._decode,
                                        lambda exc, frame: records.append(self._error(exc, time_s))):
            records.append(self._wrap(record, time_s))
        return records

    def finish(self) -> list[dict[str, Any]]:
        """Records for what is left at the end of the stream (an incomplete last telegram)."""
        left = self._framer.buffered if self.protocol == "ldmrs" else len(self._framer.buffer)
        if left:
            from drivers.sick.errors import FramingError

            return [self._error(FramingError(f"the stream ends inside a telegram: {left} bytes left over"), None)]
        return []

    def summary(self) -> dict[str, Any]:
        return {"protocol": self.protocol, "telegrams": sum(self.types.values()), "by_type": dict(self.types),
                "errors": sum(self.errors.values()), "errors_by_type": dict(self.errors),
                "first_errors": self.first_errors, "skipped_bytes": self.skipped_bytes}

    # ------------------------------------------------------------------------------------------ details
    def _decode(self, frame: Any) -> dict[str, Any]:
        if self.protocol == "ldmrs":
            from drivers.sick.ldmrs.codec import LdmrsScan, decode_message

            ld = decode_message(frame, **self._range)  # type: ignore[arg-type]  # only range keywords, all floats
            body = ld.to_dict(points=self.values) if isinstance(ld, LdmrsScan) else ld.to_dict()
            record = {"type": type(ld).__name__, "header": frame.header_dict(), **body}
        else:
            from drivers.sick.lms.scan import LmsScan
            from drivers.sick.lms.telegrams import decode_telegram

            framing: Framing = self.protocol  # type: ignore[assignment]  # a CoLa framing here (checked)
            message = decode_telegram(frame.payload, framing, **self._range)
            record = message.to_dict(self.values) if isinstance(message, LmsScan) else message.to_dict()
            record["payload_bytes"] = len(frame.payload)
        self.types[str(record.get("type"))] += 1
        return record

    def _wrap(self, record: dict[str, Any], time_s: float | None) -> dict[str, Any]:
        skipped = self.skipped_bytes - self._skipped_seen
        self._skipped_seen = self.skipped_bytes
        out = {"index": self.index, "protocol": self.protocol, "time_s": time_s, "skipped_bytes": skipped,
               **record}
        self.index += 1
        return out

    def _error(self, exc: ProtocolError, time_s: float | None) -> dict[str, Any]:
        kind = type(exc).__name__
        self.errors[kind] += 1
        if len(self.first_errors) < 10:
            self.first_errors.append(f"{kind}: {exc}")
        return self._wrap({"error": str(exc), "error_type": kind}, time_s)
