"""LMS1xx scan telegram (`sSN LMDscandata` / `sRA LMDscandata`): decode and encode, CoLa-A and CoLa-B.

`decode_scan(payload, framing)` turns one telegram payload (as a framer returns it) into an `LmsScan`: every
wire field in `.telegram` (a `ScanTelegram`), plus numpy arrays ready for use:

- `ranges` (m, float64) from DIST1: raw * scale + offset, in mm on the wire;
- `angles` (rad, float64): 0 straight ahead of the sensor, counter-clockwise positive, i.e. the device angle
  minus 90 deg, computed from the telegram's own start angle and step (never assumed);
- `valid` (bool): False for no echo (raw 0, which is unknown space, not an obstacle) and for ranges outside
  [min_range_m, max_range_m] (below 0.5 m readings come from the window, dirt or rain);
- `rssi` from RSSI1, `ranges2`/`valid2` from DIST2, `rssi2` from RSSI2 where the telegram has them.

A telegram must be consumed exactly: bytes left over, a missing field or a number that does not fit its
width raise DecodeError. `encode_scan(telegram, framing)` writes the payload back (for the emulator and
round-trip tests). Field order and widths: `../shared/reference/sick-lms1xx.md`.
"""

from __future__ import annotations

import functools
import math
import struct
from typing import Any, NamedTuple

import numpy as np

from daemon.core.lidars import LMS_MAX_RANGE_M, MIN_RANGE_M
from drivers.sick import timesync_kernels
from drivers.sick.errors import DecodeError
from drivers.sick.lms import kernels as K
from drivers.sick.lms.fields import ColaAWriter, ColaBWriter
from drivers.sick.lms.framing import Framing
from drivers.sick.lms.geometry import AHEAD_DEG, ANGLE_UNITS_PER_DEG, FULL_START_ANGLE, HALF_DEG_STEP

SCAN_NAME = "LMDscandata"
_DEG_TO_RAD = math.pi / 180.0


# ------------------------------------------------------------------------------------------ wire content
class ScanHeader(NamedTuple):
    version: int
    device_number: int
    serial_number: int
    device_status: tuple[int, int]
    telegram_counter: int
    scan_counter: int
    time_since_startup_us: int
    """Device time of the scan, us since power-on (u32: wraps after 71.6 min)."""
    time_of_transmission_us: int
    digital_inputs: tuple[int, int]
    digital_outputs: tuple[int, int]
    reserved: int
    """Layer angle on multi-layer devices; 0 on the LMS1xx."""
    scan_frequency: int
    """1/100 Hz (5000 = 50 Hz)."""
    measurement_frequency: int
    """100 Hz units (360 = 36 kHz)."""
    encoders: tuple[tuple[int, int], ...] = ()
    """(position, speed) per encoder."""

    @property
    def scan_frequency_hz(self) -> float:
        return self.scan_frequency / 100.0

    @property
    def measurement_frequency_hz(self) -> float:
        return self.measurement_frequency * 100.0


class Channel(NamedTuple):
    """One output channel: DIST1/DIST2 (mm after scaling), RSSI1/RSSI2, ..."""

    name: str
    scale: float
    offset: float
    start_angle: int
    """Device angle of the first value, 1/10000 deg (-450000 = -45 deg)."""
    step: int
    """Angle between values, 1/10000 deg."""
    values: np.ndarray
    """Raw values, uint16 (16-bit channels) or uint8 (8-bit channels)."""

    @property
    def bits(self) -> int:
        return 8 if self.values.dtype == np.uint8 else 16

    def __eq__(self, other: object) -> bool:
        return (isinstance(other, Channel) and self.name == other.name and self.bits == other.bits
                and _same_float(self.scale, other.scale) and _same_float(self.offset, other.offset)
                and self.start_angle == other.start_angle and self.step == other.step
                and np.array_equal(self.values, other.values))

    def __ne__(self, other: object) -> bool:
        return not self == other

    def to_dict(self, values: bool = True) -> dict[str, Any]:
        out: dict[str, Any] = {
            "name": self.name, "bits": self.bits, "scale": self.scale, "offset": self.offset,
            "start_angle_deg": self.start_angle / ANGLE_UNITS_PER_DEG,
            "step_deg": self.step / ANGLE_UNITS_PER_DEG, "count": int(self.values.shape[0])}
        if values:
            out["values"] = self.values.tolist()
        return out


def _same_float(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


class Position(NamedTuple):
    """Optional position block (layout as in SICK's telegram listing; not seen in a capture)."""

    x: float
    y: float
    z: float
    x_rotation: float
    y_rotation: float
    z_rotation: float
    rotation_type: int
    transmits_name: int


class ScanTime(NamedTuple):
    """Optional time block: the device's real-time clock at the scan."""

    year: int
    month: int
    day: int
    hour: int
    minute: int
    second: int
    microsecond: int


class ScanEvent(NamedTuple):
    """Optional event block (layout as in SICK's telegram listing; not seen in a capture)."""

    kind: str
    """4 characters, e.g. `FDIN`."""
    encoder_position: int
    time_us: int
    angle: int
    """1/10000 deg."""


class ScanTelegram(NamedTuple):
    """Every field of one LMDscandata telegram, as on the wire."""

    header: ScanHeader
    channels16: tuple[Channel, ...] = ()
    channels8: tuple[Channel, ...] = ()
    position: Position | None = None
    device_name: str | None = None
    comment: str | None = None
    time: ScanTime | None = None
    event: ScanEvent | None = None
    command: str = "sSN"
    """`sSN` (streamed event) or `sRA` (reply to `sRN LMDscandata`)."""

    def channel(self, name: str) -> Channel | None:
        for ch in self.channels16 + self.channels8:
            if ch.name == name:
                return ch
        return None

    def to_dict(self, values: bool = True) -> dict[str, Any]:
        h = self.header
        out: dict[str, Any] = {
            "command": self.command, "name": SCAN_NAME,
            "version": h.version, "device_number": h.device_number, "serial_number": h.serial_number,
            "serial_number_hex": f"{h.serial_number:X}", "device_status": list(h.device_status),
            "telegram_counter": h.telegram_counter, "scan_counter": h.scan_counter,
            "time_since_startup_us": h.time_since_startup_us,
            "time_of_transmission_us": h.time_of_transmission_us,
            "digital_inputs": list(h.digital_inputs), "digital_outputs": list(h.digital_outputs),
            "reserved": h.reserved, "scan_frequency_hz": h.scan_frequency_hz,
            "measurement_frequency_hz": h.measurement_frequency_hz,
            "encoders": [{"position": p, "speed": s} for p, s in h.encoders],
            "channels16": [c.to_dict(values) for c in self.channels16],
            "channels8": [c.to_dict(values) for c in self.channels8],
            "position": _block_dict(self.position), "device_name": self.device_name, "comment": self.comment,
            "time": _block_dict(self.time), "event": _block_dict(self.event)}
        return out


def _block_dict(block: Any) -> dict[str, Any] | None:
    if block is None:
        return None
    return dict(block._asdict())


# ---------------------------------------------------------------------------------------- decoded output
class LmsScan(NamedTuple):
    """A decoded scan: the wire telegram plus arrays in SI units (see the module docstring)."""

    telegram: ScanTelegram
    ranges: np.ndarray
    angles: np.ndarray
    valid: np.ndarray
    rssi: np.ndarray | None = None
    ranges2: np.ndarray | None = None
    valid2: np.ndarray | None = None
    rssi2: np.ndarray | None = None
    valid_count: int = 0

    def __eq__(self, other: object) -> bool:
        return isinstance(other, LmsScan) and self.telegram == other.telegram

    def __ne__(self, other: object) -> bool:
        return not self == other

    @property
    def header(self) -> ScanHeader:
        return self.telegram.header

    @property
    def angle_min(self) -> float:
        return float(self.angles[0]) if self.angles.shape[0] else 0.0

    @property
    def angle_increment(self) -> float:
        return float(self.angles[1] - self.angles[0]) if self.angles.shape[0] > 1 else 0.0

    def to_dict(self, values: bool = True) -> dict[str, Any]:
        out = {"type": "LmsScan", **self.telegram.to_dict(values)}
        out["angle_min_rad"] = self.angle_min
        out["angle_increment_rad"] = self.angle_increment
        out["count"] = int(self.ranges.shape[0])
        out["valid_count"] = self.valid_count
        if values:
            out["ranges_m"] = [round(r, 4) for r in self.ranges.tolist()]
            out["valid"] = self.valid.astype(np.uint8).tolist()
        return out


@functools.lru_cache(maxsize=32)
def _angles(start: int, step: int, count: int) -> np.ndarray:
    """Beam angles in rad (0 ahead, CCW positive); cached: every scan of a configured device shares them."""
    device_deg = (start + step * np.arange(count, dtype=np.float64)) / ANGLE_UNITS_PER_DEG
    out = (device_deg - AHEAD_DEG) * _DEG_TO_RAD
    out.setflags(write=False)
    return out


_EMPTY_F = np.zeros(0, dtype=np.float64)
_EMPTY_F.setflags(write=False)
_EMPTY_B = np.zeros(0, dtype=bool)
_EMPTY_B.setflags(write=False)


def _to_ranges(ch: Channel, min_m: float, max_m: float) -> tuple[np.ndarray, np.ndarray, int]:
    n = ch.values.shape[0]
    ranges = np.empty(n, dtype=np.float64)
    valid = np.empty(n, dtype=np.bool_)
    good = K.scale_ranges(ch.values, ch.scale, ch.offset, min_m, max_m, ranges, valid)
    # Read-only, as the shared angle arrays are: a scan can go to the planner (and its history) without copies.
    ranges.setflags(write=False)
    valid.setflags(write=False)
    return ranges, valid, int(good)


def _scaled(ch: Channel) -> np.ndarray:
    out: np.ndarray = ch.values * np.float64(ch.scale) + ch.offset
    out.setflags(write=False)
    return out


def scan_from_telegram(telegram: ScanTelegram, min_range_m: float = MIN_RANGE_M,
                       max_range_m: float = LMS_MAX_RANGE_M) -> LmsScan:
    """The arrays of a telegram (also used by the decoder)."""
    dist1 = rssi1 = dist2 = rssi2 = None
    for ch in telegram.channels16 + telegram.channels8:
        name = ch.name
        if name == "DIST1" and dist1 is None:
            dist1 = ch
        elif name == "RSSI1" and rssi1 is None:
            rssi1 = ch
        elif name == "DIST2" and dist2 is None:
            dist2 = ch
        elif name == "RSSI2" and rssi2 is None:
            rssi2 = ch
    if dist1 is not None:
        ranges, valid, good = _to_ranges(dist1, min_range_m, max_range_m)
        angles = _angles(dist1.start_angle, dist1.step, dist1.values.shape[0])
        n = ranges.shape[0]
    else:
        ranges, valid, good, angles, n = _EMPTY_F, _EMPTY_B, 0, _EMPTY_F, 0
    ranges2 = valid2 = None
    if dist2 is not None and dist2.values.shape[0] == n:
        ranges2, valid2, _ = _to_ranges(dist2, min_range_m, max_range_m)
    rssi = _scaled(rssi1) if rssi1 is not None and rssi1.values.shape[0] == n else None
    rssi_2 = _scaled(rssi2) if rssi2 is not None and rssi2.values.shape[0] == n else None
    return LmsScan(telegram, ranges, angles, valid, rssi, ranges2, valid2, rssi_2, good)


# -------------------------------------------------------------------------------------------- CoLa-B read
_B_HEADER = struct.Struct(">HHIBBHHIIBBBBHIIH")  # version .. measurement frequency, encoder count
_B_ENCODER = struct.Struct(">IH")
_B_CHANNEL = struct.Struct(">5sffiHH")
_B_U16 = struct.Struct(">H")
_B_POSITION = struct.Struct(">6fBB")
_B_TIME = struct.Struct(">HBBBBBI")
_B_EVENT = struct.Struct(">4sIIi")
_NO_BLOCKS = bytes(10)
_B_TIME_ONLY = struct.Struct(">HHHHHBBBBBIH")  # position, name, comment flags 0; time 1 + block; event 0
_TIME_ONLY_FLAGS = b"\0\0\0\0\0\0\0\1"


_new = tuple.__new__
_B_COMMON = struct.Struct(">HHIBBHHIIBBBBHIIHH5sffiHH")
"""The header, no encoder, one 16-bit channel and its header: the start of what an LMS1xx streams by default."""
_B_COMMON_END = 16 + _B_COMMON.size
_B_NO_8BIT_NO_BLOCKS = bytes(12)
_B_NO_8BIT_TIME_ONLY = b"\0\0" + _TIME_ONLY_FLAGS


def _decode_b_common(payload: bytes, command: str, min_m: float, max_m: float) -> LmsScan | None:
    """The scan of the layout an LMS1xx streams unless told otherwise (DIST1 only, no encoder, no 8-bit channel,
    no optional block but the time), in one struct read; None for any other layout, or a telegram that does
    not fit it, which `_decode_b` then reads field by field (and words the error). The fields and arrays are
    `_decode_b`'s and `scan_from_telegram`'s own."""
    size = len(payload)
    if size < _B_COMMON_END:
        return None
    f = _B_COMMON.unpack_from(payload, 16)
    if f[16] or f[17] != 1 or f[18] != b"DIST1":
        return None
    count = f[23]
    end = _B_COMMON_END + 2 * count
    rest = size - end
    if rest == 12 and payload.endswith(_B_NO_8BIT_NO_BLOCKS):
        time_block = None
    elif rest == 2 + _B_TIME_ONLY.size and payload.startswith(_B_NO_8BIT_TIME_ONLY, end) \
            and payload.endswith(b"\0\0"):
        time_block = ScanTime(*_B_TIME_ONLY.unpack_from(payload, end + 2)[4:11])
    else:
        return None
    # Every field given, in order: the tuples are made directly (a NamedTuple's own __new__ is a Python call each).
    header = _new(ScanHeader, (f[0], f[1], f[2], (f[3], f[4]), f[5], f[6], f[7], f[8], (f[9], f[10]),
                               (f[11], f[12]), f[13], f[14], f[15], ()))
    values = np.empty(count, dtype=np.uint16)
    ranges = np.empty(count, dtype=np.float64)
    valid = np.empty(count, dtype=np.bool_)
    good = K.be_distance_channel(payload, _B_COMMON_END, f[19], f[20], min_m, max_m, values, ranges, valid)
    ranges.setflags(write=False)  # as `_to_ranges` makes them
    valid.setflags(write=False)
    dist1 = _new(Channel, ("DIST1", f[19], f[20], f[21], f[22], values))
    telegram = _new(ScanTelegram, (header, (dist1,), (), None, None, None, time_block, None, command))
    return _new(LmsScan, (telegram, ranges, _angles(f[21], f[22], count), valid, None, None, None, None, good))


def _decode_b(payload: bytes, pos: int, command: str) -> ScanTelegram:
    size = len(payload)
    try:
        (version, devno, serial, st0, st1, tcount, scount, t_start, t_tx, in0, in1, out0, out1, reserved,
         sfreq, mfreq, n_enc) = _B_HEADER.unpack_from(payload, pos)
        pos += _B_HEADER.size
        encoders = []
        for _ in range(n_enc):
            encoders.append(_B_ENCODER.unpack_from(payload, pos))
            pos += 6
        header = ScanHeader(version, devno, serial, (st0, st1), tcount, scount, t_start, t_tx, (in0, in1),
                            (out0, out1), reserved, sfreq, mfreq, tuple(encoders))
        groups: list[tuple[Channel, ...]] = []
        for bits in (16, 8):
            (n_ch,) = _B_U16.unpack_from(payload, pos)
            pos += 2
            channels = []
            for _ in range(n_ch):
                name, scale, offset, start, step, count = _B_CHANNEL.unpack_from(payload, pos)
                pos += 21
                width = count * (bits // 8)
                if pos + width > size:
                    raise DecodeError(f"channel {name!r} of {count} values runs past the end of the telegram")
                values: np.ndarray
                if bits == 16:  # numpy's byte-swapping copy beats a kernel call here
                    values = np.frombuffer(payload, ">u2", count, pos).astype(np.uint16)
                else:
                    values = np.frombuffer(payload, np.uint8, count, pos).copy()
                pos += width
                channels.append(Channel(name.decode("latin-1"), scale, offset, start, step, values))
            groups.append(tuple(channels))
        position = name_block = comment = time_block = event = None
        rest = size - pos
        if rest == 10 and payload[pos:] == _NO_BLOCKS:  # the common cases: no optional block, or time only
            return ScanTelegram(header, groups[0], groups[1], None, None, None, None, None, command)
        if rest == _B_TIME_ONLY.size and payload[pos:pos + 8] == _TIME_ONLY_FLAGS and payload[-2:] == b"\0\0":
            fields = _B_TIME_ONLY.unpack_from(payload, pos)
            return ScanTelegram(header, groups[0], groups[1], None, None, None, ScanTime(*fields[4:11]), None,
                                command)
        (flag,) = _B_U16.unpack_from(payload, pos)
        pos += 2
        if flag:
            position = Position(*_B_POSITION.unpack_from(payload, pos))
            pos += _B_POSITION.size
        (flag,) = _B_U16.unpack_from(payload, pos)
        pos += 2
        if flag:
            name_block, pos = _b_string(payload, pos)
        (flag,) = _B_U16.unpack_from(payload, pos)
        pos += 2
        if flag:
            comment, pos = _b_string(payload, pos)
        (flag,) = _B_U16.unpack_from(payload, pos)
        pos += 2
        if flag:
            time_block = ScanTime(*_B_TIME.unpack_from(payload, pos))
            pos += _B_TIME.size
        (flag,) = _B_U16.unpack_from(payload, pos)
        pos += 2
        if flag:
            kind, enc_pos, t_us, angle = _B_EVENT.unpack_from(payload, pos)
            event = ScanEvent(kind.decode("latin-1"), enc_pos, t_us, angle)
            pos += _B_EVENT.size
    except struct.error as exc:
        raise DecodeError(f"CoLa-B LMDscandata ends early (byte {pos} of {size}): {exc}") from None
    if pos != size:
        raise DecodeError(f"CoLa-B LMDscandata has {size - pos} bytes left over after its last field")
    return ScanTelegram(header, groups[0], groups[1], position, name_block, comment, time_block, event, command)


def _b_string(payload: bytes, pos: int) -> tuple[str, int]:
    (length,) = _B_U16.unpack_from(payload, pos)
    pos += 2
    if pos + length > len(payload):
        raise DecodeError(f"string of {length} bytes runs past the end of the telegram")
    return payload[pos:pos + length].decode("latin-1"), pos + length


# -------------------------------------------------------------------------------------------- CoLa-A read
_A_HEADER_BITS = (16, 16, 32, 8, 8, 16, 16, 32, 32, 8, 8, 8, 8, 16, 32, 32, 16)
_A_HEADER_NAMES = ("version", "device number", "serial number", "device status", "device status",
                   "telegram counter", "scan counter", "time since start-up", "time of transmission",
                   "digital inputs", "digital inputs", "digital outputs", "digital outputs", "reserved",
                   "scan frequency", "measurement frequency", "encoder count")
_A_TIME_BITS = (16, 8, 8, 8, 8, 8, 32)
_A_TIME_NAMES = ("year", "month", "day", "hour", "minute", "second", "microseconds")
_A_WINDOW = 48
_KIND_OTHER = K.KIND_OTHER
_KIND_HEX = K.KIND_HEX
_F32 = struct.Struct(">f")


class _Tokens:
    """The tokenised CoLa-A payload with a cursor `i`.

    The kernel parses every token at once; fields are then read from a small window converted to Python
    lists (indexing numpy scalars one by one would cost more than the parse itself).
    """

    __slots__ = ("_w0", "_we", "_wk", "_ws", "_wv", "ends", "i", "kinds", "n", "payload", "starts", "vals")

    def __init__(self, payload: bytes) -> None:
        buf = np.frombuffer(payload, dtype=np.uint8)
        cap = len(payload) // 2 + 2
        scratch = np.empty((3, cap), dtype=np.int64)
        self.vals, self.starts, self.ends = scratch[0], scratch[1], scratch[2]
        self.kinds = np.empty(cap, dtype=np.int8)
        self.n = int(K.tokenize_cola_a(buf, self.vals, self.starts, self.ends, self.kinds))
        self.payload = payload
        self.i = 0
        self._w0 = 0  # the window is loaded on first use (the fast path never needs it)
        self._wv: list[int] = []
        self._wk: list[int] = []
        self._ws: list[int] = []
        self._we: list[int] = []

    def _load(self, i: int) -> None:
        end = min(self.n, i + _A_WINDOW)
        self._w0 = i
        self._wv = self.vals[i:end].tolist()
        self._wk = self.kinds[i:end].tolist()
        self._ws = self.starts[i:end].tolist()
        self._we = self.ends[i:end].tolist()

    def _window(self, count: int, what: str) -> int:
        """Window index of the cursor, with `count` tokens available from it."""
        i = self.i
        if i + count > self.n:
            raise DecodeError(f"CoLa-A LMDscandata ends where the {what} was expected")
        j = i - self._w0
        if j < 0 or j + count > len(self._wv):
            self._load(i)
            j = 0
        return j

    def text(self, i: int) -> str:
        if i >= self.n:
            return "<end>"
        return self.payload[int(self.starts[i]):int(self.ends[i])].decode("latin-1")

    def uints(self, bits: tuple[int, ...], names: tuple[str, ...]) -> list[int]:
        """A run of unsigned fields, validated together."""
        count = len(bits)
        j = self._window(count, names[0])
        values = self._wv[j:j + count]
        for k, (value, kind, width) in enumerate(zip(values, self._wk[j:j + count], bits)):
            if kind == _KIND_OTHER or value < 0 or value >> width:
                raise DecodeError(f"CoLa-A token {self.text(self.i + k)!r} is not a valid u{width} {names[k]}")
        self.i += count
        return values

    def uint(self, bits: int, what: str) -> int:
        j = self._window(1, what)
        value = self._wv[j]
        if self._wk[j] == _KIND_OTHER or value < 0 or value >> bits:
            raise DecodeError(f"CoLa-A token {self.text(self.i)!r} is not a valid u{bits} {what}")
        self.i += 1
        return value

    def sint(self, bits: int, what: str) -> int:
        j = self._window(1, what)
        value, kind = self._wv[j], self._wk[j]
        if kind == _KIND_HEX:
            if value >> bits:
                raise DecodeError(f"CoLa-A token {self.text(self.i)!r} is wider than an i{bits} {what}")
            if value >> (bits - 1):
                value -= 1 << bits
        elif kind == _KIND_OTHER or not -(1 << (bits - 1)) <= value < (1 << (bits - 1)):
            raise DecodeError(f"CoLa-A token {self.text(self.i)!r} is not a valid i{bits} {what}")
        self.i += 1
        return value

    def real(self, what: str) -> float:
        j = self._window(1, what)
        if self._wk[j] != _KIND_HEX or self._we[j] - self._ws[j] != 8:
            raise DecodeError(f"CoLa-A token {self.text(self.i)!r} is not a REAL (8 hex digits) {what}")
        self.i += 1
        return float(_F32.unpack(self._wv[j].to_bytes(4, "big"))[0])

    def word(self, size: int, what: str) -> str:
        j = self._window(1, what)
        start, end = self._ws[j], self._we[j]
        if end - start != size:
            raise DecodeError(f"CoLa-A token {self.text(self.i)!r} is not a {size}-character {what}")
        self.i += 1
        return self.payload[start:end].decode("latin-1")

    def channel_header(self) -> tuple[str, float, float, int, int, int]:
        """name, scale, offset, start angle, step, count: six tokens read in one go."""
        j = self._window(6, "channel header")
        wv, wk, ws, we = self._wv, self._wk, self._ws, self._we
        i = self.i
        if we[j] - ws[j] != 5:
            raise DecodeError(f"CoLa-A token {self.text(i)!r} is not a 5-character channel name")
        for k in (1, 2):
            if wk[j + k] != _KIND_HEX or we[j + k] - ws[j + k] != 8:
                raise DecodeError(f"CoLa-A token {self.text(i + k)!r} is not a REAL (8 hex digits)")
        start, kind = wv[j + 3], wk[j + 3]
        if kind == _KIND_HEX:
            if start >> 32:
                raise DecodeError(f"CoLa-A token {self.text(i + 3)!r} is wider than an i32 start angle")
            if start >> 31:
                start -= 1 << 32
        elif kind == _KIND_OTHER or not -(1 << 31) <= start < (1 << 31):
            raise DecodeError(f"CoLa-A token {self.text(i + 3)!r} is not a valid i32 start angle")
        step, count = wv[j + 4], wv[j + 5]
        for k, value in ((4, step), (5, count)):
            if wk[j + k] == _KIND_OTHER or value < 0 or value >> 16:
                raise DecodeError(f"CoLa-A token {self.text(i + k)!r} is not a valid u16 "
                                  + ("angular step" if k == 4 else "value count"))
        self.i += 6
        name = self.payload[ws[j]:we[j]].decode("latin-1")
        scale = _F32.unpack(wv[j + 1].to_bytes(4, "big"))[0]
        offset = _F32.unpack(wv[j + 2].to_bytes(4, "big"))[0]
        return name, scale, offset, start, step, count

    def string(self, what: str) -> str:
        length = self.uint(16, f"{what} length")
        begin = int(self.ends[self.i - 1]) + 1
        end = begin + length
        if end > len(self.payload):
            raise DecodeError(f"CoLa-A {what} of {length} characters runs past the end of the telegram")
        if end < len(self.payload) and self.payload[end] != 0x20:
            raise DecodeError(f"CoLa-A {what} of {length} characters is not followed by a space")
        text = self.payload[begin:end].decode("latin-1")
        if length:  # the string may hold spaces: continue at the first token after it
            self.i = int(np.searchsorted(self.starts[:self.n], end + 1))
        return text

    def values(self, count: int, bits: int, name: str) -> np.ndarray:
        if self.i + count > self.n:
            raise DecodeError(f"CoLa-A channel {name} announces {count} values but the telegram ends first")
        out = np.empty(count, dtype=np.uint16 if bits == 16 else np.uint8)
        bad = K.copy_channel_values(self.vals, self.kinds, self.i, count, (1 << bits) - 1, out)
        if bad >= 0:
            raise DecodeError(f"CoLa-A channel {name} value {self.text(int(bad))!r} is not a u{bits}")
        self.i += count
        return out


def _f32(bits: int) -> float:
    return float(_F32.unpack(bits.to_bytes(4, "big"))[0])


def _decode_a(payload: bytes, command: str) -> ScanTelegram:
    """Fast path: the numba walk over the tokens for well-formed common telegrams; else the general path."""
    tok = _Tokens(payload)
    out = np.empty(K.WALK_OUT_SIZE, dtype=np.int64)
    count_out = K.walk_cola_a_scan(tok.vals, tok.kinds, tok.starts, tok.ends, tok.n, out)
    if count_out < 0:
        return _decode_a_general(tok, command)
    f = out[:count_out].tolist()
    n_enc = f[16]
    encoders = tuple((f[17 + 2 * k], f[18 + 2 * k]) for k in range(n_enc))
    header = ScanHeader(f[0], f[1], f[2], (f[3], f[4]), f[5], f[6], f[7], f[8], (f[9], f[10]), (f[11], f[12]),
                        f[13], f[14], f[15], encoders)
    j = 17 + 2 * n_enc
    groups: list[tuple[Channel, ...]] = []
    for dtype in (np.uint16, np.uint8):
        channels = []
        for _ in range(f[j]):
            name_tok, scale, offset, start, step, count, first = f[j + 1:j + 8]
            name = payload[int(tok.starts[name_tok]):int(tok.ends[name_tok])].decode("latin-1")
            values = tok.vals[first:first + count].astype(dtype)
            channels.append(Channel(name, _f32(scale), _f32(offset), start, step, values))
            j += 7
        j += 1
        groups.append(tuple(channels))
    position = time_block = event = None
    if f[j]:
        position = Position(_f32(f[j + 1]), _f32(f[j + 2]), _f32(f[j + 3]), _f32(f[j + 4]), _f32(f[j + 5]),
                            _f32(f[j + 6]), f[j + 7], f[j + 8])
        j += 8
    j += 1
    if f[j]:
        time_block = ScanTime(*f[j + 1:j + 8])
        j += 7
    j += 1
    if f[j]:
        kind_tok = f[j + 1]
        kind = payload[int(tok.starts[kind_tok]):int(tok.ends[kind_tok])].decode("latin-1")
        event = ScanEvent(kind, f[j + 2], f[j + 3], f[j + 4])
    return ScanTelegram(header, groups[0], groups[1], position, None, None, time_block, event, command)


def _decode_a_general(tok: _Tokens, command: str) -> ScanTelegram:
    """Every layout (strings in the name and comment blocks), and the wording of every error."""
    tok.i = 2  # command and name, checked by the caller
    (version, devno, serial, st0, st1, tcount, scount, t_start, t_tx, in0, in1, out0, out1, reserved,
     sfreq, mfreq, n_enc) = tok.uints(_A_HEADER_BITS, _A_HEADER_NAMES)
    encoders = tuple((tok.uint(32, "encoder position"), tok.uint(16, "encoder speed")) for _ in range(n_enc))
    header = ScanHeader(version, devno, serial, (st0, st1), tcount, scount, t_start, t_tx, (in0, in1),
                        (out0, out1), reserved, sfreq, mfreq, encoders)
    groups: list[tuple[Channel, ...]] = []
    for bits in (16, 8):
        channels = []
        for _ in range(tok.uint(16, f"{bits}-bit channel count")):
            name, scale, offset, start, step, count = tok.channel_header()
            channels.append(Channel(name, scale, offset, start, step, tok.values(count, bits, name)))
        groups.append(tuple(channels))
    position = name_block = comment = time_block = event = None
    if tok.uint(16, "position flag"):
        x, y, z, rx, ry, rz = (tok.real("position") for _ in range(6))
        position = Position(x, y, z, rx, ry, rz, tok.uint(8, "rotation type"), tok.uint(8, "transmits-name flag"))
    if tok.uint(16, "name flag"):
        name_block = tok.string("device name")
    if tok.uint(16, "comment flag"):
        comment = tok.string("comment")
    if tok.uint(16, "time flag"):
        time_block = ScanTime(*tok.uints(_A_TIME_BITS, _A_TIME_NAMES))
    if tok.uint(16, "event flag"):
        event = ScanEvent(tok.word(4, "event type"), tok.uint(32, "event encoder position"),
                          tok.uint(32, "event time"), tok.sint(32, "event angle"))
    if tok.i != tok.n:
        raise DecodeError(f"CoLa-A LMDscandata has {tok.n - tok.i} tokens left over after its last field "
                          f"(first: {tok.text(tok.i)!r})")
    return ScanTelegram(header, groups[0], groups[1], position, name_block, comment, time_block, event, command)


# ------------------------------------------------------------------------------------------------- public
def is_scan_payload(payload: bytes) -> bool:
    """True for `sSN LMDscandata ...` and `sRA LMDscandata ...` (not `LMDscandatacfg`)."""
    return payload[3:16] == b" LMDscandata " and payload[:3] in (b"sSN", b"sRA") and len(payload) > 16


def decode_scan_telegram(payload: bytes, framing: Framing) -> ScanTelegram:
    """The wire fields of one LMDscandata payload (command and name included)."""
    if not is_scan_payload(payload):
        raise DecodeError(f"not an LMDscandata telegram: {payload[:24]!r}")
    command = payload[:3].decode()
    if framing == "cola-b":
        return _decode_b(payload, 16, command)
    return _decode_a(payload, command)


def decode_scan(payload: bytes, framing: Framing, min_range_m: float = MIN_RANGE_M,
                max_range_m: float = LMS_MAX_RANGE_M) -> LmsScan:
    """One LMDscandata payload to an `LmsScan` (wire fields plus ranges, angles, validity, RSSI)."""
    if framing == "cola-b" and is_scan_payload(payload):
        scan = _decode_b_common(payload, _COMMANDS[payload[:3]], min_range_m,
                                max_range_m)
        if scan is not None:
            return scan
    return scan_from_telegram(decode_scan_telegram(payload, framing), min_range_m, max_range_m)


_COMMANDS = {b"sSN": "sSN", b"sRA": "sRA"}


def encode_scan(telegram: ScanTelegram, framing: Framing) -> bytes:
    """The payload (without framing) of `telegram`."""
    h = telegram.header
    head = (h.version, h.device_number, h.serial_number, *h.device_status, h.telegram_counter, h.scan_counter,
            h.time_since_startup_us, h.time_of_transmission_us, *h.digital_inputs, *h.digital_outputs,
            h.reserved, h.scan_frequency, h.measurement_frequency, len(h.encoders))
    prefix = f"{telegram.command} {SCAN_NAME} ".encode()
    w: ColaAWriter | ColaBWriter
    if framing == "cola-b":
        parts = [prefix, _B_HEADER.pack(*head)]
        parts += [_B_ENCODER.pack(p, s) for p, s in h.encoders]
        for group, dtype in ((telegram.channels16, ">u2"), (telegram.channels8, "u1")):
            parts.append(_B_U16.pack(len(group)))
            for ch in group:
                parts.append(_B_CHANNEL.pack(ch.name.encode("latin-1"), ch.scale, ch.offset, ch.start_angle,
                                             ch.step, ch.values.shape[0]))
                parts.append(np.asarray(ch.values).astype(dtype).tobytes())
        w = ColaBWriter()
    else:
        w = ColaAWriter()
        for bits, value in zip(_A_HEADER_BITS, head):
            w.uint(f"u{bits}", value)
        for p, s in h.encoders:
            w.uint("u32", p)
            w.uint("u16", s)
        for group, kind in ((telegram.channels16, "u16"), (telegram.channels8, "u8")):
            w.uint("u16", len(group))
            for ch in group:
                w.fixed(5, ch.name)
                w.real(ch.scale)
                w.real(ch.offset)
                w.sint("i32", ch.start_angle)
                w.uint("u16", ch.step)
                w.uint("u16", ch.values.shape[0])
                if ch.values.shape[0]:
                    limit = 0xFFFF if kind == "u16" else 0xFF
                    values = np.asarray(ch.values)
                    if values.min() < 0 or values.max() > limit:
                        raise ValueError(f"channel {ch.name} has values outside a {kind}")
                    w.raw(b" ".join(b"%X" % v for v in values.tolist()))
        parts = [prefix]
    _write_blocks(w, telegram)
    return b"".join(parts) + w.getvalue()


def _write_blocks(w: ColaAWriter | ColaBWriter, t: ScanTelegram) -> None:
    w.uint("u16", 1 if t.position else 0)
    if t.position:
        p = t.position
        for value in (p.x, p.y, p.z, p.x_rotation, p.y_rotation, p.z_rotation):
            w.real(value)
        w.uint("u8", p.rotation_type)
        w.uint("u8", p.transmits_name)
    for text in (t.device_name, t.comment):
        w.uint("u16", 0 if text is None else 1)
        if text is not None:
            w.string(text)
    w.uint("u16", 1 if t.time else 0)
    if t.time:
        tm = t.time
        w.uint("u16", tm.year)
        for value in (tm.month, tm.day, tm.hour, tm.minute, tm.second):
            w.uint("u8", value)
        w.uint("u32", tm.microsecond)
    w.uint("u16", 1 if t.event else 0)
    if t.event:
        w.fixed(4, t.event.kind)
        w.uint("u32", t.event.encoder_position)
        w.uint("u32", t.event.time_us)
        w.sint("i32", t.event.angle)


def make_scan_telegram(ranges_m: np.ndarray | list[float], *, start_angle: int = FULL_START_ANGLE,
                       step: int = HALF_DEG_STEP,
                       serial_number: int = 18090362, telegram_counter: int = 0, scan_counter: int = 0,
                       time_us: int = 0, scan_frequency: int = 5000, rssi: np.ndarray | None = None,
                       time: ScanTime | None = None, command: str = "sSN") -> ScanTelegram:
    """A telegram as an LMS151 would send it, from ranges in m (0 = no echo): for emulators and tests."""
    raw = np.clip(np.rint(np.asarray(ranges_m, dtype=np.float64) * 1000.0), 0, 0xFFFF).astype(np.uint16)
    channels16 = [Channel("DIST1", 1.0, 0.0, start_angle, step, raw)]
    channels8: list[Channel] = []
    if rssi is not None:
        channels8.append(Channel("RSSI1", 1.0, 0.0, start_angle, step, np.asarray(rssi, dtype=np.uint8)))
    header = ScanHeader(1, 1, serial_number, (0, 0), telegram_counter & 0xFFFF, scan_counter & 0xFFFF,
                        time_us & 0xFFFFFFFF, (time_us + 700) & 0xFFFFFFFF, (0, 0), (0, 0), 0, scan_frequency,
                        360, ())
    return ScanTelegram(header, tuple(channels16), tuple(channels8), time=time, command=command)


_warm = False


def warm_up() -> None:
    """Compile (or load from the cache) every kernel now, not on the first scan of a live link.

    The first call in a process costs up to ~1.5 s without a numba cache; later calls nothing.
    """
    global _warm
    if _warm:
        return
    telegram = make_scan_telegram([0.0, 1.0], rssi=np.array([1, 2]))
    for framing in ("cola-a", "cola-b"):
        decode_scan(encode_scan(telegram, framing), framing)
    K.xor_fold(b"sSN LMDscandata")  # the CoLa-B framer's checksum
    K.be_distance_channel(b"\0\1", 0, 1.0, 0.0, MIN_RANGE_M, LMS_MAX_RANGE_M, np.empty(1, np.uint16), np.empty(1),
                          np.empty(1, np.bool_))  # the default layout's fast path
    timesync_kernels.warm_up()  # every scan's device time then goes through the clock mapper's kernels
    _warm = True


__all__ = ["Channel", "LmsScan", "Position", "ScanEvent", "ScanHeader", "ScanTelegram", "ScanTime",
           "decode_scan", "decode_scan_telegram", "encode_scan", "is_scan_payload", "make_scan_telegram",
           "scan_from_telegram", "warm_up"]
