"""LD-MRS scan data (0x2202): decode the little-endian body into numpy arrays, and encode it back.

The hot path is one numba pass over the point records: range (m), horizontal angle (rad), validity, and the
3D point (sensor frame, x ahead, y left, z up). Sines and cosines come from tables indexed by angle tick, so no
trigonometry runs per point.

Elevations follow the device's geometry (`beam_tilt_rad` and `upside_down`, read from parameters 0x3302 and
0x1109; SICK's libsick_ldmrs `getVAngleOfLayer`): the layer offset (layer - 1.5) * 0.8 deg (layer 0 lowest),
plus or minus the effective mirror tilt at the beam's horizontal angle h,

    elevation = (layer - 1.5) * 0.8 deg + m * c(h),   c(h) = -tilt * sqrt(2) * sin(h / 2 - 45 deg)

with m = +1 on the rear mirror side (scan flag 0x400), -1 on the front side, and the sign flipped in upside-down
mode: at h = 0 the front side looks `tilt` lower and the rear side `tilt` higher (the 8-layer devices' two
interleaved sets of four layers). A 4-layer LD-MRS reports tilt 0, where this is the fixed layer table.

If the scan's processing flags say the device added a horizontal angle offset (bit 6, 0x40), the mounting yaw
the scan header carries is taken off every angle again, so that angles are in the sensor's own frame and the
configured mounting yaw is applied exactly once (the client zeroes the stored mounting, so this is for devices
or captures set up elsewhere).

A scan whose tail is zero records (the device or a capture cut the scan short and filled it with zeros) is
trimmed: the zero records are dropped and `dropped_points` / `damage` say so, or
`decode_scan(..., reject_damaged=True)` raises `DecodeError`. A zero record has angle, distance, echo width
and reserved all zero; its layer and flag bytes may survive, as in the real log's first scan, where record
133 keeps layer 1 and flags 0x40 with everything else zero, and every record from 134 on is all zero. (A
real point at angle 0 with no echo cannot end a scan: scans end near -50 deg.)
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from daemon.core.jit import njit
from daemon.core.lidars import (
    LDMRS_FLAG_CLUTTER,
    LDMRS_FLAG_DIRT,
    LDMRS_FLAG_GROUND,
    LDMRS_FLAG_TRANSPARENT,
    LDMRS_FLAGS,
    LDMRS_MAX_RANGE_M,
    MIN_RANGE_M,
)
from daemon.core.limits import MAX_RANGE_LIMIT_M
from drivers.sick import timesync_kernels
from drivers.sick.errors import DecodeError
from drivers.sick.ldmrs.framing import ntp_to_seconds

SCAN_HEADER = struct.Struct("<HHHQQHhhHhhhhhhH")
SCAN_HEADER_SIZE = SCAN_HEADER.size  # 44
POINT_SIZE = 10

POINT_DTYPE = np.dtype([("layer_echo", "u1"), ("flags", "u1"), ("angle_ticks", "<i2"), ("distance_cm", "<u2"),
                        ("echo_width_cm", "<u2"), ("reserved", "<u2")])
"""One point record as on the wire."""
assert POINT_DTYPE.itemsize == POINT_SIZE

TICKS_PER_ROTATION = 11520
"""32 ticks per degree."""

LAYER_SPACING = math.radians(0.8)
LAYER_ELEVATIONS = tuple((layer - 1.5) * LAYER_SPACING for layer in range(4))
"""Elevation of layers 0..3, rad: -1.2, -0.4, +0.4, +1.2 deg (layer 0 lowest)."""

FLAG_TRANSPARENT = LDMRS_FLAG_TRANSPARENT
FLAG_CLUTTER = LDMRS_FLAG_CLUTTER
FLAG_GROUND = LDMRS_FLAG_GROUND
FLAG_DIRT = LDMRS_FLAG_DIRT
POINT_FLAGS_MASK = FLAG_TRANSPARENT | FLAG_CLUTTER | FLAG_GROUND | FLAG_DIRT
"""The documented point flag bits; other bits occur (0x40 in the real capture) and are masked off."""
POINT_FLAG_NAMES = {bit: name for name, bit in LDMRS_FLAGS.items()}

SCAN_FLAG_MIRROR_REAR = 0x0400
"""Scan flag: the scan was taken with the rear side of the rotating mirror (it alternates scan by scan)."""
SCAN_FLAG_HORIZONTAL_OFFSET = 0x0040
"""Processing flag: the device added a horizontal angle offset (the stored mounting yaw) to every angle."""
SCAN_FLAG_NAMES = {0x0001: "ground_detection", 0x0002: "dirt_detection", 0x0004: "rain_detection",
                   0x0020: "transparency_detection", SCAN_FLAG_HORIZONTAL_OFFSET: "horizontal_offset_added",
                   SCAN_FLAG_MIRROR_REAR: "rear_mirror_side"}
"""Scan (processing) flag bits as libsick_ldmrs documents them; the others are internal and not evaluated."""

STATUS_FREQUENCY_REACHED = 0x0008
STATUS_EXTERNAL_SYNC = 0x0010
STATUS_SYNCED = 0x0020
STATUS_SYNC_MASTER = 0x0040
STATUS_NAMES = {STATUS_FREQUENCY_REACHED: "frequency_reached", STATUS_EXTERNAL_SYNC: "external_sync",
                STATUS_SYNCED: "synced", STATUS_SYNC_MASTER: "sync_master"}
"""Scanner status bits documented for the LD-MRS; the others (0x0303 in the capture's 0x030B) are not."""

DEFAULT_MIN_RANGE_M = MIN_RANGE_M
DEFAULT_MAX_RANGE_M = LDMRS_MAX_RANGE_M

_TABLES: dict[int, np.ndarray] = {}
_TILT_TABLES: dict[tuple[int, float], np.ndarray] = {}
_NO_TILT = np.zeros((2, 1))
_ELEVATION = np.array([np.cos(LAYER_ELEVATIONS), np.sin(LAYER_ELEVATIONS)])


def mirror_tilt_rad(horizontal_rad: np.ndarray | float, beam_tilt_rad: float) -> np.ndarray:
    """c(h): the elevation the mirror tilt adds on the rear side at horizontal angle h (rad, in -pi .. pi)."""
    return -beam_tilt_rad * math.sqrt(2.0) * np.sin(np.asarray(horizontal_rad) / 2.0 - math.pi / 4.0)


def mirror_sign(mirror_rear: bool, upside_down: bool) -> float:
    """+1 where the tilt raises the beam (rear mirror side), -1 where it lowers it; upside-down flips it."""
    sign = 1.0 if mirror_rear else -1.0
    return -sign if upside_down else sign


def _tilt_tables(ticks_per_rotation: int, beam_tilt_rad: float) -> np.ndarray:
    """cos (row 0) and sin (row 1) of c(h) for every tick 0..tpr-1, h taken in (-pi, pi] as the device's."""
    key = (ticks_per_rotation, beam_tilt_rad)
    tables = _TILT_TABLES.get(key)
    if tables is None:
        ticks = np.arange(ticks_per_rotation)
        ticks = np.where(ticks > ticks_per_rotation // 2, ticks - ticks_per_rotation, ticks)
        c = mirror_tilt_rad(ticks * (2 * math.pi / ticks_per_rotation), beam_tilt_rad)
        tables = np.array([np.cos(c), np.sin(c)])
        if len(_TILT_TABLES) >= 4:  # one device has one tilt; garbage input must not grow this
            _TILT_TABLES.clear()
        _TILT_TABLES[key] = tables
    return tables


def _tables(ticks_per_rotation: int) -> np.ndarray:
    """cos (row 0) and sin (row 1) of every tick 0..tpr-1. Few values exist (11520 in practice): cached."""
    tables = _TABLES.get(ticks_per_rotation)
    if tables is None:
        angles = np.arange(ticks_per_rotation) * (2 * math.pi / ticks_per_rotation)
        tables = np.array([np.cos(angles), np.sin(angles)])
        if len(_TABLES) >= 4:  # garbage input must not grow this without bound
            _TABLES.clear()
        _TABLES[ticks_per_rotation] = tables
    return tables


@njit
def _convert(raw: np.ndarray, offset: int, count: int, tables: np.ndarray, elevation: np.ndarray, min_cm: int,
             max_cm: int, scale: float, yaw_ticks: int, tilt: np.ndarray, tilt_sign: float, polar: np.ndarray,
             xyz: np.ndarray, layers: np.ndarray, echoes: np.ndarray, point_flags: np.ndarray,
             valid: np.ndarray) -> int:
    """Trim the zero-record tail, then fill polar[0..1] = range m, angle rad, xyz[i] = x, y, z and layer, echo,
    masked flags and validity for the kept records. Returns how many records were kept.

    `yaw_ticks` is taken off every angle (a horizontal offset the device added); with `tilt_sign` +-1 the
    elevation of each point is its layer's turned by +-c(h) (`tilt` holds cos, sin of c per tick), with 0 the
    layer's alone."""
    kept = 0
    for i in range(count - 1, -1, -1):
        base = offset + i * 10
        for j in range(2, 10):  # angle, distance, width, reserved; layer and flags bytes may survive the damage
            if raw[base + j] != 0:
                kept = i + 1
                break
        if kept:
            break
    tpr = tables.shape[1]
    for i in range(kept):
        base = offset + i * 10
        layer_echo = raw[base]
        layer = layer_echo & 0x0F
        ticks = np.int64(np.int16(raw[base + 2] | (raw[base + 3] << 8))) - yaw_ticks
        dist_cm = raw[base + 4] | (raw[base + 5] << 8)
        r = dist_cm * 0.01
        polar[0, i] = r
        polar[1, i] = ticks * scale
        layers[i] = layer
        echoes[i] = layer_echo >> 4
        point_flags[i] = raw[base + 1] & 0x0F
        if layer < 4:
            k = ticks if ticks >= 0 else ticks + tpr
            if k < 0 or k >= tpr:  # beyond one rotation: only in malformed data
                k = ticks % tpr
            cos_e = elevation[0, layer]
            sin_e = elevation[1, layer]
            if tilt_sign != 0.0:  # turn the layer's elevation by +-c(h)
                cos_c = tilt[0, k]
                sin_c = tilt_sign * tilt[1, k]
                cos_e, sin_e = cos_e * cos_c - sin_e * sin_c, sin_e * cos_c + cos_e * sin_c
            horizontal = r * cos_e
            xyz[i, 0] = horizontal * tables[0, k]
            xyz[i, 1] = horizontal * tables[1, k]
            xyz[i, 2] = r * sin_e
            valid[i] = dist_cm >= min_cm and dist_cm <= max_cm  # min_cm >= 1: distance 0 is never valid
        else:  # not a documented layer: no geometry, never valid
            xyz[i, 0] = np.nan
            xyz[i, 1] = np.nan
            xyz[i, 2] = np.nan
            valid[i] = False
    return kept


@dataclass(eq=False, slots=True)
class LdmrsScan:
    """One scan (0x2202); treat it as read-only (not frozen only because that costs 3 us per scan). Its decoded
    arrays are read-only numpy arrays.

    Arrays are index-aligned, one entry per kept point, in the device's order (descending angle). Angles are
    radians, 0 ahead, counter-clockwise positive.

    `valid` is True for a real echo within [min_range_m, max_range_m]: distance 0 is *no echo*, never an
    obstacle. Point flags (`flags`, masked to FLAG_*) mark transparent, clutter, ground and dirt echoes; they
    stay valid measurements, and `obstacle_mask()` leaves them out.
    """

    scan_number: int
    status: int
    sync_phase_offset: int
    start_ntp: int
    end_ntp: int
    ticks_per_rotation: int
    start_angle_ticks: int
    end_angle_ticks: int
    mounting_yaw_ticks: int
    mounting_pitch_ticks: int
    mounting_roll_ticks: int
    mounting_x_cm: int
    mounting_y_cm: int
    mounting_z_cm: int
    scan_flags: int
    records: np.ndarray = field(repr=False)
    """The kept point records as on the wire (POINT_DTYPE): unmasked flags, ticks, cm."""
    range_m: np.ndarray = field(repr=False)
    angle_rad: np.ndarray = field(repr=False)
    valid: np.ndarray = field(repr=False)
    xyz_m: np.ndarray = field(repr=False)
    """(N, 3) C-contiguous points in the sensor frame, m (NaN for a record whose layer is not 0..3)."""
    layer: np.ndarray = field(repr=False)
    echo: np.ndarray = field(repr=False)
    flags: np.ndarray = field(repr=False)
    """Point flags masked to the documented bits (FLAG_*)."""
    declared_points: int
    """The point count in the scan header."""
    dropped_points: int = 0
    """Zero records trimmed from the scan's tail (a damaged scan); 0 for a healthy scan."""
    damage: str | None = None
    """What was wrong with a damaged scan, for the log; None for a healthy scan."""
    min_range_m: float = DEFAULT_MIN_RANGE_M
    max_range_m: float = DEFAULT_MAX_RANGE_M
    beam_tilt_rad: float = 0.0
    """The device's beam tilt the elevations were computed with."""
    upside_down: bool = False
    """The device's upside-down mode the elevations were computed with."""
    yaw_offset_ticks: int = 0
    """The horizontal offset taken off every angle (the mounting yaw, when the device had added it), ticks."""

    data_type = 0x2202

    @property
    def point_count(self) -> int:
        return len(self.range_m)

    @property
    def start_s(self) -> float:
        """Sweep start, device seconds (NTP; since power-on without sync)."""
        return ntp_to_seconds(self.start_ntp)

    @property
    def end_s(self) -> float:
        return ntp_to_seconds(self.end_ntp)

    @property
    def mirror_rear(self) -> bool:
        """True for a scan from the rear mirror side (scan flag 0x400); alternates between scans."""
        return bool(self.scan_flags & SCAN_FLAG_MIRROR_REAR)

    @property
    def start_angle_rad(self) -> float:
        return self.start_angle_ticks * 2 * math.pi / self.ticks_per_rotation

    @property
    def end_angle_rad(self) -> float:
        return self.end_angle_ticks * 2 * math.pi / self.ticks_per_rotation

    @property
    def x(self) -> np.ndarray:
        return self.xyz_m[:, 0]

    @property
    def y(self) -> np.ndarray:
        return self.xyz_m[:, 1]

    @property
    def z(self) -> np.ndarray:
        return self.xyz_m[:, 2]

    @property
    def horizontal_offset_added(self) -> bool:
        """True if the device added a horizontal angle offset to the angles on the wire (processing flag 0x40)."""
        return bool(self.scan_flags & SCAN_FLAG_HORIZONTAL_OFFSET)

    @property
    def angle_ticks(self) -> np.ndarray:
        """Angles as on the wire, ticks (`angle_rad` has the horizontal offset, if any, taken off)."""
        return self.records["angle_ticks"]

    @property
    def distance_cm(self) -> np.ndarray:
        return self.records["distance_cm"]

    @property
    def echo_width_m(self) -> np.ndarray:
        """Echo pulse width, m (a wider echo: a larger or more reflective target)."""
        return self.records["echo_width_cm"] * 0.01

    @property
    def elevation_rad(self) -> np.ndarray:
        """Elevation of each point, rad: the layer's, turned by the mirror tilt on this mirror side."""
        base = (self.layer.astype(np.float64) - 1.5) * LAYER_SPACING
        if self.beam_tilt_rad == 0.0:
            return base
        h = (self.angle_rad + math.pi) % (2 * math.pi) - math.pi
        return base + mirror_sign(self.mirror_rear, self.upside_down) * mirror_tilt_rad(h, self.beam_tilt_rad)

    def obstacle_mask(self, exclude_flags: int = FLAG_CLUTTER | FLAG_GROUND | FLAG_DIRT) -> np.ndarray:
        """Valid points whose flags carry none of `exclude_flags`: candidates for obstacles."""
        return self.valid & ((self.flags & exclude_flags) == 0)

    def encode_body(self) -> bytes:
        """The scan body (kept records; the declared count becomes the kept count)."""
        return self.header_bytes(len(self.records)) + self.records.tobytes()

    def header_bytes(self, point_count: int) -> bytes:
        return SCAN_HEADER.pack(self.scan_number, self.status, self.sync_phase_offset, self.start_ntp,
                                self.end_ntp, self.ticks_per_rotation, self.start_angle_ticks,
                                self.end_angle_ticks, point_count, self.mounting_yaw_ticks,
                                self.mounting_pitch_ticks, self.mounting_roll_ticks, self.mounting_x_cm,
                                self.mounting_y_cm, self.mounting_z_cm, self.scan_flags)

    def to_dict(self, points: bool = True) -> dict[str, Any]:
        """JSON-serialisable: every header field, and per point layer, echo, flags, angle, distance, width."""
        out: dict[str, Any] = {
            "message": "scan", "scan_number": self.scan_number, "status": f"0x{self.status:04X}",
            "status_bits": [name for bit, name in STATUS_NAMES.items() if self.status & bit],
            "sync_phase_offset": self.sync_phase_offset, "start_time_s": self.start_s, "end_time_s": self.end_s,
            "ticks_per_rotation": self.ticks_per_rotation, "start_angle_ticks": self.start_angle_ticks,
            "end_angle_ticks": self.end_angle_ticks, "start_angle_deg": math.degrees(self.start_angle_rad),
            "end_angle_deg": math.degrees(self.end_angle_rad), "declared_points": self.declared_points,
            "points": self.point_count, "dropped_points": self.dropped_points, "damage": self.damage,
            "mounting": {"yaw_ticks": self.mounting_yaw_ticks, "pitch_ticks": self.mounting_pitch_ticks,
                         "roll_ticks": self.mounting_roll_ticks, "x_cm": self.mounting_x_cm,
                         "y_cm": self.mounting_y_cm, "z_cm": self.mounting_z_cm},
            "scan_flags": f"0x{self.scan_flags:04X}", "mirror_side": "rear" if self.mirror_rear else "front",
            "scan_flag_bits": [name for bit, name in SCAN_FLAG_NAMES.items() if self.scan_flags & bit],
            "beam_tilt_rad": self.beam_tilt_rad, "upside_down": self.upside_down,
            "yaw_offset_ticks": self.yaw_offset_ticks,
            "valid_points": int(self.valid.sum()),
            "layer_counts": [int(n) for n in np.bincount(self.layer, minlength=4)[:4]],
        }
        if points:
            out["point_fields"] = ["layer", "echo", "flags", "angle_ticks", "distance_cm", "echo_width_cm"]
            out["point_values"] = np.stack(
                [self.layer, self.echo, self.flags, self.records["angle_ticks"], self.records["distance_cm"],
                 self.records["echo_width_cm"]], axis=1).astype(np.int64).tolist()
        return out


def range_limits_cm(min_range_m: float, max_range_m: float) -> tuple[int, int]:
    """The range limits at the device's 1 cm resolution: valid iff min_cm <= distance_cm <= max_cm. ValueError for
    limits that are not finite metres within [0, 1000] (NaN, inf or 1e300 must never reach the kernel)."""
    if not (0.0 <= min_range_m <= MAX_RANGE_LIMIT_M and 0.0 <= max_range_m <= MAX_RANGE_LIMIT_M):
        raise ValueError(f"range limits must be finite metres within [0, {MAX_RANGE_LIMIT_M:g}], got {min_range_m} "
                         f"and {max_range_m}")
    return max(1, math.ceil(min_range_m * 100 - 1e-6)), math.floor(max_range_m * 100 + 1e-6)


def decode_scan(body: bytes, *, min_range_m: float = DEFAULT_MIN_RANGE_M, max_range_m: float = DEFAULT_MAX_RANGE_M,
                reject_damaged: bool = False, beam_tilt_rad: float = 0.0, upside_down: bool = False) -> LdmrsScan:
    """Decode a 0x2202 body. Raises `DecodeError` when the body does not match its own point count, or (with
    `reject_damaged`) when its tail is zero records.

    `beam_tilt_rad` and `upside_down` are the device's (parameters 0x3302, 0x1109; see the module doc)."""
    size = len(body)
    if size < SCAN_HEADER_SIZE:
        raise DecodeError(f"LD-MRS scan body of {size} bytes is shorter than the {SCAN_HEADER_SIZE}-byte scan header")
    (number, status, sync, start_ntp, end_ntp, tpr, start_ticks, end_ticks, count, yaw, pitch, roll, mx, my, mz,
     flags) = SCAN_HEADER.unpack_from(body)
    if size != SCAN_HEADER_SIZE + POINT_SIZE * count:
        raise DecodeError(f"LD-MRS scan {number}: header says {count} points ({SCAN_HEADER_SIZE + POINT_SIZE * count}"
                          f" bytes) but the body has {size} bytes")
    if tpr == 0:
        raise DecodeError(f"LD-MRS scan {number}: 0 angle ticks per rotation")
    raw = np.frombuffer(body, dtype=np.uint8)
    polar = np.empty((2, count))
    xyz = np.empty((count, 3))
    # Each array the planner takes (points, flags, validity, layer) is its own allocation, made read-only below,
    # so that `PointScan.adopt` holds it as it is instead of copying it.
    layers = np.empty(count, dtype=np.uint8)
    echoes = np.empty(count, dtype=np.uint8)
    point_flags = np.empty(count, dtype=np.uint8)
    valid = np.empty(count, dtype=np.bool_)
    yaw_offset = yaw if flags & SCAN_FLAG_HORIZONTAL_OFFSET else 0
    if beam_tilt_rad == 0.0:
        tilt, tilt_sign = _NO_TILT, 0.0
    else:
        tilt, tilt_sign = _tilt_tables(tpr, beam_tilt_rad), mirror_sign(bool(flags & SCAN_FLAG_MIRROR_REAR),
                                                                         upside_down)
    kept = _convert(raw, SCAN_HEADER_SIZE, count, _tables(tpr), _ELEVATION, *range_limits_cm(min_range_m, max_range_m),
                    2 * math.pi / tpr, yaw_offset, tilt, tilt_sign, polar, xyz, layers, echoes, point_flags, valid)
    for array in (polar, xyz, layers, echoes, point_flags, valid):
        array.setflags(write=False)
    dropped = count - kept
    damage = None
    if dropped:
        damage = (f"LD-MRS scan {number} damaged: {dropped} of {count} point records, from record {kept} on, are "
                  f"zero (no angle, distance or width); dropped them, kept {kept}")
        if reject_damaged:
            raise DecodeError(damage)
        polar = polar[:, :kept]  # views, so a trimmed scan's arrays are copied into a PointScan
        xyz = xyz[:kept]
        layers, echoes, point_flags, valid = layers[:kept], echoes[:kept], point_flags[:kept], valid[:kept]
    records = np.frombuffer(body, dtype=POINT_DTYPE, count=kept, offset=SCAN_HEADER_SIZE)
    return LdmrsScan(number, status, sync, start_ntp, end_ntp, tpr, start_ticks, end_ticks, yaw, pitch, roll, mx, my,
                     mz, flags, records, polar[0], polar[1], valid, xyz, layers, echoes, point_flags, count, dropped,
                     damage, min_range_m, max_range_m, beam_tilt_rad, upside_down, yaw_offset)


def make_scan_body(*, scan_number: int, layer: np.ndarray, angle_ticks: np.ndarray, distance_cm: np.ndarray,
                   echo: np.ndarray | None = None, flags: np.ndarray | None = None,
                   echo_width_cm: np.ndarray | None = None, status: int = 0x030B, start_ntp: int = 0,
                   end_ntp: int = 0, ticks_per_rotation: int = TICKS_PER_ROTATION, start_angle_ticks: int | None = None,
                   end_angle_ticks: int | None = None, scan_flags: int = 0, sync_phase_offset: int = 0,
                   mounting: tuple[int, int, int, int, int, int] = (0, 0, 0, 0, 0, 0)) -> bytes:
    """A 0x2202 body from point values in device units (ticks, cm): for emulators, tests and the simulator."""
    n = len(layer)
    records = np.zeros(n, dtype=POINT_DTYPE)
    echo_values = np.zeros(n, dtype=np.uint8) if echo is None else np.asarray(echo, dtype=np.uint8)
    records["layer_echo"] = (np.asarray(layer, dtype=np.uint8) & 0x0F) | (echo_values << 4)
    records["flags"] = 0 if flags is None else flags
    records["angle_ticks"] = angle_ticks
    records["distance_cm"] = distance_cm
    records["echo_width_cm"] = 0 if echo_width_cm is None else echo_width_cm
    ticks = np.asarray(angle_ticks)
    first = int(ticks.max()) if n and start_angle_ticks is None else (start_angle_ticks or 0)
    last = int(ticks.min()) if n and end_angle_ticks is None else (end_angle_ticks or 0)
    header = SCAN_HEADER.pack(scan_number, status, sync_phase_offset, start_ntp, end_ntp, ticks_per_rotation,
                              first, last, n, *mounting, scan_flags)
    return header + records.tobytes()


_warm = False


def warm_up() -> None:
    """Compile (or load from the cache) the scan kernel and the clock mapper's now, not on the first scan of a
    live link.

    It decodes a two-point scan through `decode_scan`, so the kernel gets exactly the argument types real
    bodies give it. The first call in a process costs about a second without a numba cache; later calls nothing.
    """
    global _warm
    if _warm:
        return
    body = make_scan_body(scan_number=0, layer=np.array([0, 1]), angle_ticks=np.array([100, -100]),
                          distance_cm=np.array([1000, 2000]))
    decode_scan(body)
    decode_scan(body, beam_tilt_rad=0.02)  # the same specialisation: no second compilation
    timesync_kernels.warm_up()  # every scan's device time then goes through the clock mapper's kernels
    _warm = True
