"""CoLa stream framers (sans-IO): feed any bytes, get whole telegram payloads.

    framer = ColaBFramer()
    framer.feed(data)
    while True:
        try:
            frame = framer.next_frame()     # Frame, or None = need more data
        except FramingError as exc:         # ChecksumError is a FramingError
            log(exc); continue              # the bad bytes are already consumed: keep calling
        if frame is None:
            break
        handle(frame.payload)

CoLa-A: `STX <ASCII> ETX`. A telegram starts with STX and a CoLa command (`sXX`); anything else (bytes before
an STX, an STX-ETX span without a command, stray STX bytes) is garbage, skipped and counted. An STX seen
before the ETX means the telegram in progress was cut short (a dropped or truncated write): one FramingError,
and framing restarts at the next telegram start.

CoLa-B: `02 02 02 02`, u32 big-endian payload length, payload, XOR checksum of the payload. A start is a marker
followed by a length and a CoLa command; other 0x02 runs are garbage (so a stray 0x02 just before a real marker
does not hide it). A length above `max_payload` is absurd (no LMS telegram comes near it): FramingError, and
the framer resyncs at the next start. A length is never trusted over where the next telegram starts: a start
inside the claimed telegram (a truncated telegram followed by a whole one, or a corrupt length) is a
FramingError at once, and framing goes on there, instead of waiting for the claimed number of bytes. A bad
checksum consumes the telegram and raises ChecksumError.

Garbage costs one search and, where it breaks a telegram, one error per run, never one per byte: every byte
is searched a bounded number of times, so framing is linear in the bytes fed, garbage or not.
Both framers hold at most `max_payload` plus one 64 KiB read of unparsed data in a `ReceiveBuffer`.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from drivers.sick.buffer import ReceiveBuffer
from drivers.sick.errors import ChecksumError, FramingError

Framing = Literal["cola-a", "cola-b"]

STX = 0x02
ETX = 0x03
COLA_B_MARKER = b"\x02\x02\x02\x02"
DEFAULT_MAX_PAYLOAD = 64 * 1024
"""A 1081-value LMS1xx scan with two echoes and RSSI is under 9 KiB; an LMS5xx with five echoes under 25 KiB."""


@dataclass(frozen=True, slots=True)
class Frame:
    """One telegram payload as cut from the stream (without STX/ETX or CoLa-B header and checksum)."""

    payload: bytes
    framing: Framing
    skipped: int = 0
    """Garbage bytes skipped just before this telegram."""


_xor_reduce = np.bitwise_xor.reduce


def xor_checksum(payload: bytes) -> int:
    """The CoLa-B checksum: XOR of every payload byte (numpy, not numba: framing a capture needs no JIT)."""
    return int(_xor_reduce(np.frombuffer(payload, np.uint8))) if payload else 0


def frame_cola_a(payload: bytes) -> bytes:
    if b"\x02" in payload or b"\x03" in payload:
        raise ValueError("a CoLa-A payload cannot contain STX or ETX")
    return b"\x02" + payload + b"\x03"


def frame_cola_b(payload: bytes) -> bytes:
    return COLA_B_MARKER + struct.pack(">I", len(payload)) + payload + bytes((xor_checksum(payload),))


def frame(payload: bytes, framing: Framing) -> bytes:
    return frame_cola_a(payload) if framing == "cola-a" else frame_cola_b(payload)


class _Framer:
    framing: Framing

    def __init__(self, max_payload: int = DEFAULT_MAX_PAYLOAD) -> None:
        if max_payload <= 0:
            raise ValueError(f"max_payload must be positive, got {max_payload}")
        self.max_payload = max_payload
        # Room for one maximal telegram plus a whole socket read behind it.
        self.buffer = ReceiveBuffer(max_size=max_payload + 9 + 65536)
        self.frames = 0
        self.errors = 0
        self._pending_skip = 0
        # Bytes from the current start already searched: CoLa-A, none of them is an STX or ETX; CoLa-B, no
        # plausible start begins before this offset. A telegram arriving in small reads is searched once.
        self._searched = 0

    def feed(self, data: bytes | bytearray | memoryview) -> None:
        self.buffer.feed(data)

    def reset(self) -> None:
        """Forget buffered bytes (a new connection must not continue an old telegram)."""
        self.buffer.clear()
        self._pending_skip = 0
        self._searched = 0

    @property
    def skipped(self) -> int:
        """Garbage bytes skipped so far (including those lost to the buffer limit)."""
        return self.buffer.skipped + self.buffer.dropped

    def next_frame(self) -> Frame | None:
        raise NotImplementedError

    def _skip(self, n: int) -> None:
        self._pending_skip += self.buffer.skip(n)

    def _skip_to(self, index: int) -> int:
        """Skip the bytes before `index` (a resync); returns how many went."""
        self._searched = 0
        before = self._pending_skip
        self._skip(index)
        return self._pending_skip - before

    def _emit(self, payload: bytes) -> Frame:
        skipped, self._pending_skip = self._pending_skip, 0
        self.frames += 1
        return Frame(payload, self.framing, skipped)

    def _error(self, exc: FramingError) -> FramingError:
        self.errors += 1
        self._pending_skip = 0  # the bytes thrown away so far belong to this error, not to the next frame
        return exc


class ColaAFramer(_Framer):
    """Cuts `STX ... ETX` telegrams from a byte stream."""

    framing: Framing = "cola-a"

    def next_frame(self) -> Frame | None:
        buf = self.buffer
        while True:
            start = buf.find_byte(STX)
            if start < 0:
                self._skip(len(buf))
                self._searched = 0
                return None
            if start:
                self._skip(start)
                self._searched = 0
            # Search for the end only in bytes not searched before (a big telegram arriving in small reads).
            end = self._find_end(1 + self._searched)
            if end < 0:
                self._searched = max(0, len(buf) - 1)
                if self._searched > self.max_payload:
                    self._skip(1)
                    self._searched = 0
                    raise self._error(FramingError(
                        f"CoLa-A telegram without ETX within {self.max_payload} bytes: skipped its STX"))
                return None
            self._searched = 0
            if buf.byte_at(end) == STX:
                if not _is_command(buf.peek(3, 1)):
                    self._skip_to_start()
                    continue
                # Cut short. Resync at the last telegram start before the next ETX, the only one that can be whole:
                # one error for all before it (a chain of cut telegrams, a run of 0x02), not one per telegram.
                etx = buf.find_byte(ETX, end)
                last = buf.search_last(_A_START, end, etx if etx >= 0 else None)
                skipped = self._skip_to(last) if last >= 0 else self._skip_to_start(end)
                raise self._error(FramingError(
                    f"CoLa-A telegram cut short: a new STX {end - 1} bytes in, before any ETX; {skipped} bytes "
                    "skipped"))
            data = buf.take(end + 1)
            if not (len(data) > 4 and data[1] == 0x73 and 65 <= data[2] <= 90 and 65 <= data[3] <= 90):
                # Not a telegram (every one starts with a CoLa command): garbage, counted as such.
                buf.skipped += len(data)
                self._pending_skip += len(data)
                self._skip_to_start()
                continue
            if end - 1 > self.max_payload:
                raise self._error(FramingError(f"CoLa-A telegram of {end - 1} bytes exceeds {self.max_payload}"))
            return self._emit(data[1:-1])

    def _skip_to_start(self, begin: int = 1) -> int:
        """Skip to the next plausible start (STX and `sXX`) at or after `begin`, or to what could still become
        one at the end: garbage runs (stray STX, STX-ETX pairs without a command) go in one regex search."""
        following = self.buffer.search(_A_START, begin)
        return self._skip_to(following if following >= 0 else _tail_start(self.buffer, _A_PARTIAL_START, 4))

    def _find_end(self, start: int) -> int:
        """The first ETX or STX at or after `start` (each scan bounded by the first ETX), or -1."""
        buf = self.buffer
        etx = buf.find_byte(ETX, start)
        stx = buf.find_byte(STX, start, etx if etx >= 0 else None)
        return stx if stx >= 0 else etx


class ColaBFramer(_Framer):
    """Cuts `02020202 <u32 length> <payload> <xor>` telegrams from a byte stream.

    `checksum` computes the XOR of a payload (`bytes`); the default is numpy's. The scan client, which runs
    numba kernels anyway, passes its compiled one (a quarter of the cost per scan in the daemon).
    """

    framing: Framing = "cola-b"

    def __init__(self, max_payload: int = DEFAULT_MAX_PAYLOAD,
                 checksum: Callable[[bytes], int] = xor_checksum) -> None:
        super().__init__(max_payload)
        self.checksum = checksum

    def next_frame(self) -> Frame | None:
        # The usual cases first, judged in the buffer's storage without copies: nothing buffered, or a whole
        # telegram at the front with its checksum right and no start inside it. The checks are the general
        # path's own (same bounds, same searches), so either path gives the same frame; anything else, or a
        # telegram that fails a check, goes the general way, which also words the errors.
        data, s = self.buffer.window()
        size = len(data) - s
        if not size:
            self._searched = 0
            return None
        if size >= _START_SIZE and data.startswith(COLA_B_MARKER, s) and data[s + 8] == 0x73 \
                and 65 <= data[s + 9] <= 90 and 65 <= data[s + 10] <= 90:
            length = int.from_bytes(data[s + 4:s + 8], "big")
            total = 9 + length
            if length <= self.max_payload and total <= size:
                stop = total + _START_SIZE - 1 if total + _START_SIZE - 1 < size else size
                begin = self._searched or 1
                if stop - begin < _START_SIZE or data.find(COLA_B_MARKER, s + begin, s + stop - _START_SIZE + 4) < 0:
                    payload = bytes(data[s + 8:s + 8 + length])
                    if data[s + total - 1] == self.checksum(payload):
                        self._searched = 0
                        self.buffer.consume(total)
                        return self._emit(payload)
        return self._next_frame_general()

    def _next_frame_general(self) -> Frame | None:
        buf = self.buffer
        head = buf.peek(_START_SIZE)
        if not (len(head) == _START_SIZE and head[:4] == COLA_B_MARKER and head[8] == 0x73
                and 65 <= head[9] <= 90 and 65 <= head[10] <= 90):  # the usual case, checked inline
            # A start is a marker followed by a length and a CoLa command (`sXX`). Four 0x02 bytes that are not
            # (garbage, or a 0x02 just before the real marker) are passed in one regex search, not byte by byte.
            start = _plausible_start(buf, 0, len(buf), None)
            if start < 0:
                self._skip(_tail_start(buf, _PARTIAL_START, _START_SIZE))
                self._searched = 0
                return None
            self._skip(start)
            self._searched = 0
            head = buf.peek(_START_SIZE)
        length = int.from_bytes(head[4:8], "big")
        if length > self.max_payload:
            # Resync at the next plausible start; everything up to it (however many bad starts) is one error.
            following = self._find_start(1, len(buf))
            skipped = self._skip_to(following if following > 0 else _tail_start(buf, _PARTIAL_START, _START_SIZE))
            raise self._error(FramingError(
                f"CoLa-B length {length} exceeds the limit of {self.max_payload} bytes: {skipped} bytes skipped, "
                "resyncing"))
        total = 8 + length + 1
        size = len(buf)
        # The length is checked against where the next telegram starts, never trusted: a plausible start inside
        # the claimed telegram, or across its last bytes where those are here, means this one was cut short or
        # its length is corrupt. Resync there at once, not after `length` more bytes (a corrupt 60,000 would hold
        # every later scan back for a second). Each byte is looked at once while the telegram arrives.
        stop = total + _START_SIZE - 1 if total + _START_SIZE - 1 < size else size
        begin = self._searched or 1
        inner = -1
        if stop - begin >= _START_SIZE:
            if buf.has(COLA_B_MARKER, begin, stop - _START_SIZE + 4):  # a marker that may start a telegram: rare
                inner = self._find_start(begin, stop)
            else:
                self._searched = stop - _START_SIZE + 1
        if inner > 0:
            # Follow a chain of cut telegrams (each holding the start of the next) to the last: one error for all.
            while (following := _plausible_start(buf, inner + 1, self._claim_end(inner), self.max_payload)) > 0:
                inner = following
            skipped = self._skip_to(inner)
            raise self._error(FramingError(
                f"CoLa-B telegram claiming {length} payload bytes cut short or with a corrupt length: a telegram "
                f"starts inside it; {skipped} bytes skipped, resyncing there"))
        if size < total:
            return None
        self._searched = 0
        payload = buf.peek(length, 8)  # one copy of the telegram on the good path
        expected = int(self.checksum(payload))
        received = buf.byte_at(total - 1)
        if received != expected:
            inner = buf.find(COLA_B_MARKER, 4, total - 4 - len(COLA_B_MARKER))
            self._skip(inner if inner > 0 else total)
            raise self._error(ChecksumError(
                f"CoLa-B checksum 0x{received:02X} != 0x{expected:02X} over {length} payload bytes"
                + (f"; resyncing at a start marker {inner} bytes in" if inner > 0 else "")))
        buf.consume(total)
        return self._emit(payload)

    def _find_start(self, begin: int, stop: int) -> int:
        """`_plausible_start` in [begin, stop); remembers how far nothing was found, so no byte is searched twice."""
        index = _plausible_start(self.buffer, begin, stop, self.max_payload)
        if index < 0:
            self._searched = max(self._searched, stop - _START_SIZE + 1)
        return index

    def _claim_end(self, index: int) -> int:
        """How far the bytes here may hold a start inside the telegram claimed at `index`."""
        return min(len(self.buffer), index + 9 + _length_at(self.buffer, index) + _START_SIZE - 1)


def _plausible_start(buf: ReceiveBuffer, begin: int, stop: int, max_payload: int | None) -> int:
    """Index of a plausible CoLa-B start (marker, a length within `max_payload` unless None, `sXX`) wholly in
    [begin, stop), or -1. A plain marker search first (fast on telegrams, which hold none), then the regex."""
    last = stop - _START_SIZE  # the last index with the bytes to judge a start
    if last < begin:
        return -1
    index = buf.find(COLA_B_MARKER, begin, last - begin)
    if index >= 0 and not _is_command(buf.peek(3, index + 8)):
        index = buf.search(_START, index + 1, stop)
    while index >= 0:
        if max_payload is None or _length_at(buf, index) <= max_payload:
            return index
        index = buf.search(_START, index + 1, stop)
    return -1


def _is_command(head: bytes) -> bool:
    """`sXX`: every CoLa payload starts with a command (sRN, sRA, sWN, sMN, sAN, sEN, sEA, sSN, sFA, ...)."""
    return len(head) == 3 and head[0] == 0x73 and 65 <= head[1] <= 90 and 65 <= head[2] <= 90


def _tail_start(buf: ReceiveBuffer, partial: re.Pattern[bytes], size: int) -> int:
    """Where the last bytes that could still begin a start of `size` bytes (too few to match yet) begin; all
    bytes before are garbage."""
    for index in range(max(0, len(buf) - size + 1), len(buf)):
        if partial.fullmatch(buf.peek(size, index)):
            return index
    return len(buf)


def _length_at(buf: ReceiveBuffer, index: int) -> int:
    (length,) = struct.unpack(">I", buf.peek(4, index + 4))
    return int(length)


_A_START = re.compile(rb"\x02(?=s[A-Z][A-Z])")
_A_PARTIAL_START = re.compile(rb"\x02(s[A-Z]?)?")
_START_SIZE = 11
"""Bytes needed to judge a CoLa-B start: marker, length, `sXX`."""
_START = re.compile(rb"\x02\x02\x02\x02(?=[\x00-\xff]{4}s[A-Z][A-Z])")
_PARTIAL_START = re.compile(rb"\x02{1,4}|\x02{4}[\x00-\xff]{0,4}|\x02{4}[\x00-\xff]{4}(s[A-Z]?)?")
"""What the last bytes of the buffer may be while they can still become a start."""


def make_framer(framing: Framing, max_payload: int = DEFAULT_MAX_PAYLOAD,
                checksum: Callable[[bytes], int] = xor_checksum) -> ColaAFramer | ColaBFramer:
    """A framer for `framing`; `checksum` is CoLa-B's (see `ColaBFramer`)."""
    return ColaAFramer(max_payload) if framing == "cola-a" else ColaBFramer(max_payload, checksum)
