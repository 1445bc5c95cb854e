"""Sans-IO decoding and encoding of the i-MiEV broadcast frames, with the 0x236 counter and CRC checks.

`BroadcastDecoder.feed(arbitration_id, data, recv_ns)` takes one received frame and returns a typed
`BroadcastSample`, `None` for an id the DBC does not describe, or raises a `BroadcastFrameError` (wrong
length, bad CRC: counted in `health`, values not used). No bus, no clock. `signals(arbitration_id, data)` is
`feed` without the sample: the same checks and counts, the decoded signals alone (read-only); the driver's
listener, live and in replay, takes it (a sample and a copy of its signals per frame cost more than the rest).

Most frames on the bus repeat the bytes of an earlier one (a gear, a pedal, a car standing still), so the
decoder keeps the DBC decode of the last `MEMO_PER_ID` distinct payloads of each id: a repeated payload is
not decoded again. Only payloads that decoded are kept; the length, CRC and counter checks, and the counts in
`health`, run on every frame as before (a kept 0x236 payload passed its CRC, which depends on the bytes only).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field

import can
from cantools.database.can import Database, Message, Signal

from drivers.obd2.crc import crc8_j1850
from drivers.obd2.dbc import STEERING_COUNTER, STEERING_ID
from drivers.obd2.errors import BroadcastFrameError, CrcError

COUNTER_MODULO = 16
MEMO_PER_ID = 256
"""Distinct payloads whose decode is kept per frame id (the oldest goes first): a bounded memory on any bus."""


@dataclass(frozen=True, slots=True)
class BroadcastSample:
    """One decoded broadcast frame: physical values in the DBC's units (deg, km/h, km, %)."""

    frame_id: int
    name: str
    signals: dict[str, float]
    recv_ns: int


@dataclass
class BroadcastHealth:
    """Counters of what was wrong on the bus; all zero on a healthy bus."""

    frames: Counter[int] = field(default_factory=Counter)
    """Good frames decoded, by id."""
    length_errors: Counter[int] = field(default_factory=Counter)
    """Frames of a known id with the wrong length, by id."""
    decode_errors: Counter[int] = field(default_factory=Counter)
    """Frames the DBC could not decode, by id."""
    crc_errors: int = 0
    """0x236 frames whose CRC-8 did not match (their values are dropped)."""
    counter_repeated: int = 0
    """0x236 frames with the same rolling counter as the previous one."""
    counter_skipped: int = 0
    """0x236 frames whose rolling counter jumped (lost frames, or a sender fault)."""
    counters_skipped_total: int = 0
    """How many counter values were skipped in all, summed over the jumps."""

    @property
    def total_errors(self) -> int:
        return (sum(self.length_errors.values()) + sum(self.decode_errors.values()) + self.crc_errors
                + self.counter_repeated + self.counter_skipped)

    def as_dict(self) -> dict[str, object]:
        return {
            "frames": {f"0x{k:03X}": v for k, v in sorted(self.frames.items())},
            "length_errors": {f"0x{k:03X}": v for k, v in sorted(self.length_errors.items())},
            "decode_errors": {f"0x{k:03X}": v for k, v in sorted(self.decode_errors.items())},
            "crc_errors": self.crc_errors,
            "counter_repeated": self.counter_repeated,
            "counter_skipped": self.counter_skipped,
            "counters_skipped_total": self.counters_skipped_total,
        }


def steering_counter(data: bytes | bytearray) -> int:
    """The 0x236 rolling counter: the high nibble of D4."""
    return data[4] >> 4


class BroadcastDecoder:
    """Decode the DBC's frames; check length, the 0x236 CRC and rolling counter."""

    def __init__(self, db: Database, *, memo_per_id: int = MEMO_PER_ID) -> None:
        self._messages: dict[int, Message] = {m.frame_id: m for m in db.messages if not m.is_extended_frame}
        self._memo_per_id = memo_per_id
        """0: every frame is decoded (the straightforward path, for the tests and the benchmark)."""
        self._known: dict[int, tuple[Message, int, str, dict[bytes, dict[str, float]]]] = {
            frame_id: (message, message.length, message.name, {}) for frame_id, message in self._messages.items()}
        """Per id: the DBC message, its length and name, and the memo (payload -> its decoded signals, handed
        out read-only by `signals`; each sample gets a copy)."""
        self._last_counter: int | None = None
        self.health = BroadcastHealth()

    @property
    def frame_ids(self) -> frozenset[int]:
        return frozenset(self._messages)

    @property
    def memoised(self) -> int:
        """Payloads whose decode is kept now, over all ids (at most `memo_per_id` each)."""
        return sum(len(known[3]) for known in self._known.values())

    def feed_message(self, msg: can.Message, recv_ns: int) -> BroadcastSample | None:
        return self._sample(msg.arbitration_id, self.message_signals(msg), recv_ns)

    def feed(self, arbitration_id: int, data: bytes | bytearray, recv_ns: int) -> BroadcastSample | None:
        return self._sample(arbitration_id, self.signals(arbitration_id, data), recv_ns)

    def _sample(self, arbitration_id: int, signals: Mapping[str, float] | None,
                recv_ns: int) -> BroadcastSample | None:
        if signals is None:
            return None
        return BroadcastSample(arbitration_id, self._known[arbitration_id][2], dict(signals), recv_ns)

    def message_signals(self, msg: can.Message) -> Mapping[str, float] | None:
        """`signals` of a python-can message: None for an error, remote or extended frame too."""
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return None
        return self.signals(msg.arbitration_id, msg.data)

    def signals(self, arbitration_id: int, data: bytes | bytearray) -> Mapping[str, float] | None:
        """What `feed` checks, counts and decodes, without the sample: the decoder's own (memoised) signals,
        to be read at once and neither kept nor changed; None for an id the DBC does not describe. The
        driver's listener takes this path: a sample and a copy of its signals per frame are most of the
        cost of a frame whose payload repeats."""
        known = self._known.get(arbitration_id)
        if known is None:
            return None
        message, length, name, memo = known
        if len(data) != length:
            self.health.length_errors[arbitration_id] += 1
            raise BroadcastFrameError(
                f"frame 0x{arbitration_id:03X} ({name}) has {len(data)} bytes, the DBC says {length}")
        payload = bytes(data)
        signals = memo.get(payload)
        if signals is None:
            if arbitration_id == STEERING_ID:
                self._check_steering(data)
            signals = self._decode(message, data)
            if self._memo_per_id > 0:
                if len(memo) >= self._memo_per_id:
                    del memo[next(iter(memo))]
                memo[payload] = signals
        elif arbitration_id == STEERING_ID:
            self._check_counter(data)  # the CRC of these bytes passed when they were decoded
        self.health.frames[arbitration_id] += 1
        return signals

    def _decode(self, message: Message, data: bytes | bytearray) -> dict[str, float]:
        try:
            signals = message.decode(data, decode_choices=False)  # type: ignore[arg-type]  # any buffer decodes
        except Exception as exc:  # cantools' errors are not one family
            self.health.decode_errors[message.frame_id] += 1
            raise BroadcastFrameError(f"frame 0x{message.frame_id:03X} ({message.name}): {exc}") from exc
        return signals  # type: ignore[return-value]  # decode_choices=False: numbers only

    def _check_steering(self, data: bytes | bytearray) -> None:
        expected = crc8_j1850(data[:7])
        if data[7] != expected:
            self.health.crc_errors += 1
            raise CrcError(f"frame 0x236: CRC 0x{data[7]:02X}, expected 0x{expected:02X} over D0..D6 "
                           f"{bytes(data[:7]).hex()}; values dropped")
        self._check_counter(data)

    def _check_counter(self, data: bytes | bytearray) -> None:
        counter = steering_counter(data)
        last = self._last_counter
        self._last_counter = counter
        if last is None:
            return
        step = (counter - last) % COUNTER_MODULO
        if step == 0:
            self.health.counter_repeated += 1
        elif step != 1:
            self.health.counter_skipped += 1
            self.health.counters_skipped_total += step - 1

    def reset_counter(self) -> None:
        """Forget the last counter (after a deliberate gap, e.g. a replay jump), so no skip is counted."""
        self._last_counter = None


class BroadcastEncoder:
    """Frames from physical values, for the emulator and the tests: the same DBC, CRC and counter filled in."""

    def __init__(self, db: Database) -> None:
        self._messages: dict[int, Message] = {m.frame_id: m for m in db.messages}

    def message(self, frame_id: int) -> Message:
        return self._messages[frame_id]

    def encode(self, frame_id: int, signals: dict[str, float], *, counter: int | None = None) -> bytes:
        """Encode `signals` (DBC units; missing signals are raw 0). For 0x236, sets the counter and CRC."""
        message = self._messages[frame_id]
        values: dict[str, float] = {signal.name: _raw_zero(signal) for signal in message.signals}
        values.update(signals)
        if frame_id == STEERING_ID:
            values[STEERING_COUNTER] = (counter or 0) % COUNTER_MODULO
            values["SteeringCrc"] = 0
        data = bytearray(message.encode(values, scaling=True, strict=True))
        if frame_id == STEERING_ID:
            data[7] = crc8_j1850(data[:7])
        return bytes(data)

    def frame(self, frame_id: int, signals: dict[str, float], *, counter: int | None = None,
              timestamp: float = 0.0) -> can.Message:
        return can.Message(arbitration_id=frame_id, is_extended_id=False, timestamp=timestamp,
                           data=self.encode(frame_id, signals, counter=counter))


def _raw_zero(signal: Signal) -> float:
    """The physical value of raw 0, so an unset signal encodes as zero bits."""
    return signal.offset
