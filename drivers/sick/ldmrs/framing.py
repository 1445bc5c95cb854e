"""LD-MRS framing: the 24-byte big-endian header with magic AFFEC0C2, as a sans-IO stream framer.

    framer = LdmrsFramer()
    framer.feed(data)                   # any bytes, split anywhere
    while (frame := framer.next_frame()) is not None:
        ...                              # LdmrsFrame: header fields + body bytes

`next_frame()` returns None when it needs more bytes. Bytes before a magic are garbage: skipped and counted
(`garbage_bytes`). A header that declares an absurd size raises `FramingError`, and so does a frame whose next
magic starts before its declared end: in its header (a header cut short), in its body, or across its last
bytes (a frame cut short, followed by the next one). The declared size is never trusted over where the next
frame actually starts, so a cut frame and the next real one never become one message. The framer has already
moved past the bad bytes, so the next call resynchronises on the following magic. Each byte is searched once,
and memory is bounded by the `ReceiveBuffer`.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import NoReturn

from drivers.sick.buffer import ReceiveBuffer
from drivers.sick.errors import FramingError

MAGIC = b"\xaf\xfe\xc0\xc2"
_MAGIC_SIZE = len(MAGIC)
_MAGIC_FIRST = MAGIC[0]
HEADER_SIZE = 24
_HEADER = struct.Struct(">4sIIBBHII")

MAX_BODY_SIZE = 256 * 1024
"""Largest body accepted. The biggest real message is a scan of 4 layers x 3 echoes x 880 beams (0.125 deg over
110 deg): 44 + 10560 x 10 = 105,644 bytes."""

DATA_TYPE_COMMAND = 0x2010
DATA_TYPE_REPLY = 0x2020
DATA_TYPE_ERROR = 0x2030
DATA_TYPE_SCAN = 0x2202
DATA_TYPE_OBJECTS = 0x2221
DATA_TYPE_VEHICLE_STATE = 0x2805
DATA_TYPE_SENSOR_INFO = 0x7100

DATA_TYPE_NAMES = {
    DATA_TYPE_COMMAND: "command", DATA_TYPE_REPLY: "command_reply", DATA_TYPE_ERROR: "error_warning",
    DATA_TYPE_SCAN: "scan", DATA_TYPE_OBJECTS: "objects", DATA_TYPE_VEHICLE_STATE: "vehicle_state",
    DATA_TYPE_SENSOR_INFO: "sensor_info",
}

NTP_FRACTION = 1 << 32


def ntp_to_seconds(ntp: int) -> float:
    """A 64-bit NTP time (seconds << 32 | fraction) in seconds. Without NTP sync: seconds since power-on."""
    return (ntp >> 32) + (ntp & 0xFFFFFFFF) / NTP_FRACTION


def seconds_to_ntp(seconds: float) -> int:
    """Seconds (>= 0, < 2**32) as a 64-bit NTP time."""
    if not 0 <= seconds < NTP_FRACTION:
        raise ValueError(f"NTP time out of range: {seconds} s")
    whole = int(seconds)
    fraction = min(NTP_FRACTION - 1, round((seconds - whole) * NTP_FRACTION))
    return (whole << 32) | fraction


@dataclass(frozen=True, slots=True)
class LdmrsFrame:
    """One message as framed: the header fields and the (little-endian) body bytes.

    `ntp` is the header time: 64-bit NTP (seconds << 32 | fraction), seconds since power-on without sync.
    """

    data_type: int
    body: bytes
    device_id: int = 0
    ntp: int = 0
    previous_size: int = 0
    reserved: int = 0
    """The header's reserved byte, kept as received (0 from real devices), so that a frame encodes to its bytes."""

    @property
    def body_size(self) -> int:
        return len(self.body)

    @property
    def time_s(self) -> float:
        """Header time in seconds."""
        return ntp_to_seconds(self.ntp)

    @property
    def type_name(self) -> str:
        return DATA_TYPE_NAMES.get(self.data_type, f"0x{self.data_type:04X}")

    def header_dict(self) -> dict[str, object]:
        """The header fields, JSON-serialisable."""
        return {"data_type": f"0x{self.data_type:04X}", "type": self.type_name, "device_id": self.device_id,
                "previous_size": self.previous_size, "body_size": self.body_size,
                "ntp_seconds": self.ntp >> 32, "ntp_fraction": self.ntp & 0xFFFFFFFF, "time_s": self.time_s}

    def encode(self) -> bytes:
        """Header + body, as on the wire."""
        return _HEADER.pack(MAGIC, self.previous_size, len(self.body), self.reserved, self.device_id, self.data_type,
                            self.ntp >> 32, self.ntp & 0xFFFFFFFF) + self.body


class LdmrsFramer:
    """Cuts an LD-MRS byte stream into `LdmrsFrame`s. Sans-IO: feed bytes, pull frames."""

    def __init__(self, *, max_body_size: int = MAX_BODY_SIZE, max_buffer: int = 1 << 20) -> None:
        if max_buffer < HEADER_SIZE + max_body_size:
            raise ValueError(f"max_buffer ({max_buffer}) must hold a header and the largest body ({max_body_size})")
        self._buffer = ReceiveBuffer(max_size=max_buffer)
        self._max_body = max_body_size
        self._max_previous = HEADER_SIZE + max_body_size  # the previous message's size, header included at most
        self._body_searched = 0  # buffer offset up to which the current frame's body holds no magic
        self.frames = 0
        """Frames returned so far."""
        self.errors = 0
        """FramingErrors raised so far."""

    @property
    def garbage_bytes(self) -> int:
        """Bytes skipped while looking for a magic (garbage between frames, remains of bad frames)."""
        return self._buffer.skipped

    @property
    def dropped_bytes(self) -> int:
        """Bytes lost because more arrived than the buffer holds (a consumer far too slow)."""
        return self._buffer.dropped

    @property
    def buffered(self) -> int:
        """Bytes held, not yet framed."""
        return len(self._buffer)

    def feed(self, data: bytes | bytearray | memoryview) -> None:
        """Add received bytes (any amount, split anywhere)."""
        if self._buffer.feed(data):
            self._body_searched = 0  # the oldest bytes went: the search position no longer applies

    def clear(self) -> None:
        """Forget buffered bytes (a new connection starts clean)."""
        self._buffer.clear()
        self._body_searched = 0

    def next_frame(self) -> LdmrsFrame | None:
        """The next complete frame, or None if more bytes are needed. Raises `FramingError` on a bad header."""
        buf = self._buffer
        if not self._sync() or len(buf) < HEADER_SIZE:
            return None
        _, previous, size, reserved, device, data_type, seconds, fraction = _HEADER.unpack(buf.peek(HEADER_SIZE))
        end = HEADER_SIZE + size
        # The frame ends where its size says; the next magic must not start before that. Look from the byte after
        # this magic (a header cut short holds the next magic too) up to the frame's end, and, where those bytes
        # are here, at a magic that straddles the end (a frame cut in its last bytes). Each byte is looked at once.
        held = len(buf)
        stop = (end + _MAGIC_SIZE - 1 if end + _MAGIC_SIZE - 1 < held else held) if size <= self._max_body else held
        start = self._body_searched or _MAGIC_SIZE
        if stop - start >= _MAGIC_SIZE:
            cut = self._find_magic(start, stop)
            if cut >= 0:
                skipped = self._skip_to(self._next_start(cut))
                self._fail(f"LD-MRS frame (data type 0x{data_type:04X}, {size}-byte body) truncated: the "
                           f"next header starts {cut} bytes after its magic, before its declared end; "
                           f"{skipped} bytes skipped")
            self._body_searched = stop - _MAGIC_SIZE + 1
        if size > self._max_body or previous > self._max_previous:
            skipped = self._skip_to(self._next_start(_MAGIC_SIZE))
            what = f"a {size}-byte body" if size > self._max_body else f"a {previous}-byte previous message"
            self._fail(f"LD-MRS header declares {what} (data type 0x{data_type:04X}), more than any message has "
                       f"({self._max_body} bytes): {skipped} bytes skipped, resynchronising")
        if held < end:
            return None
        self._body_searched = 0
        data, base = buf.window()
        body = bytes(data[base + HEADER_SIZE:base + end])
        buf.consume(end)
        self.frames += 1
        return LdmrsFrame(data_type=data_type, body=body, device_id=device, ntp=(seconds << 32) | fraction,
                          previous_size=previous, reserved=reserved)

    def _plausible(self, size: int, previous: int) -> bool:
        return size <= self._max_body and previous <= self._max_previous

    def _next_start(self, begin: int) -> int:
        """The first magic at or after `begin` whose header is plausible, or not yet whole; else where a partial
        magic could begin. Bad headers in between are passed in one go: one error per run of them."""
        buf = self._buffer
        while (index := buf.find(MAGIC, begin)) >= 0:
            if len(buf) < index + HEADER_SIZE:
                return index
            _, previous, size, *_ = _HEADER.unpack(buf.peek(HEADER_SIZE, index))
            if self._plausible(size, previous):
                return index
            begin = index + 1
        return max(begin, len(buf) - len(MAGIC) + 1)

    def _skip_to(self, index: int) -> int:
        self._body_searched = 0
        return self._buffer.skip(index)

    def _find_magic(self, start: int, end: int) -> int:
        """Index of a magic that starts in [start, end - 4], or -1. A 4-byte `find` runs at about 1 GB/s, a
        one-byte one (memchr) twenty times faster, and 0xAF is rare in real bodies: look for it first, and
        fall back to the plain search when the bytes are full of it."""
        buf = self._buffer
        last = end - len(MAGIC)
        # In the storage itself (no bytes object per candidate): candidates start in [base + start, stop).
        data, base = buf.window()
        stop = base + last + 1
        index = data.find(_MAGIC_FIRST, base + start, stop) if start <= last else -1
        for _ in range(16):
            if index < 0:
                return -1
            if data.startswith(MAGIC, index):
                return index - base
            index = data.find(_MAGIC_FIRST, index + 1, stop)
        index -= base
        return buf.find(MAGIC, index, last - index) if 0 <= index <= last else -1

    def frames_available(self) -> list[LdmrsFrame]:
        """Every complete frame now buffered; FramingErrors are counted in `errors` and skipped."""
        out: list[LdmrsFrame] = []
        while True:
            try:
                frame = self.next_frame()
            except FramingError:
                continue
            if frame is None:
                return out
            out.append(frame)

    def _sync(self) -> bool:
        """Drop bytes before the first magic. True when the buffer starts with one."""
        buf = self._buffer
        index = buf.find(MAGIC)
        if index == 0:
            return True
        self._body_searched = 0
        if index > 0:
            buf.skip(index)
            return True
        # No magic: keep only a tail that could be the start of one, so no byte is searched twice.
        if len(buf) >= len(MAGIC):
            buf.skip(len(buf) - len(MAGIC) + 1)
        return False

    def _fail(self, message: str) -> NoReturn:
        self.errors += 1
        raise FramingError(message)
