"""The planner's input types: lidar scans as plain numpy arrays, independent of any driver.

The drivers (SICK LMS1xx, LD-MRS) convert their telegrams into these; the planner never imports a driver.
Both types are frozen dataclasses that check shapes and dtypes once, at construction, and then hold their
arrays read-only, so a scan can be handed between tasks and kept in a history without copies.

Frames and units (docs/conventions.md): every value is in the SENSOR's own frame (x ahead of the sensor,
y left, z up), metres and radians, angles counter-clockwise positive with 0 straight ahead of the sensor.
`stamp_ns` is the host's monotonic clock (`daemon.core.clock.Clock.monotonic_ns`) at the moment the sweep was
measured (the driver's best estimate; the receive time when it has nothing better).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from daemon.core.lidars import (
    LDMRS_FLAG_CLUTTER,
    LDMRS_FLAG_DIRT,
    LDMRS_FLAG_GROUND,
    LDMRS_FLAG_TRANSPARENT,
    LDMRS_FLAGS,
)
from planner.errors import ScanError
from planner.records import construct

# LD-MRS point flags (byte 1 of a point record). Other bits occur on the wire and carry no meaning here.
FLAG_TRANSPARENT = LDMRS_FLAG_TRANSPARENT
FLAG_CLUTTER = LDMRS_FLAG_CLUTTER
FLAG_GROUND = LDMRS_FLAG_GROUND
FLAG_DIRT = LDMRS_FLAG_DIRT
FLAG_BITS: dict[str, int] = LDMRS_FLAGS


def _stamp(value: Any, sensor: str) -> int:
    try:
        return int(value)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ScanError(f"{sensor}: stamp_ns must be an integer number of nanoseconds: {exc}") from None


def _frozen(array: npt.ArrayLike, dtype: type, name: str, sensor: str) -> np.ndarray:
    try:
        result: np.ndarray = np.ascontiguousarray(array, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise ScanError(f"{sensor}: {name} cannot be read as {np.dtype(dtype).name}: {exc}") from None
    if result is array:  # never freeze the caller's own buffer behind their back
        result = result.copy()
    result.setflags(write=False)
    return result


_FLOAT64 = np.dtype(np.float64)
_BOOL = np.dtype(np.bool_)
_UINT8 = np.dtype(np.uint8)


def _owns_frozen(array: object, dtype: np.dtype[Any]) -> bool:
    """An array nobody can change behind a scan's back: read-only, its own memory (no writable base), of `dtype`."""
    if type(array) is not np.ndarray or array.dtype is not dtype or array.base is not None:
        return False
    flags = array.flags
    return not flags.writeable and flags.c_contiguous


@dataclass(frozen=True, eq=False)
class PolarScan:
    """One sweep of a planar scanner (LMS151): a range per beam.

    `ranges_m[i]` was measured along `angles_rad[i]`. `valid[i]` is the driver's verdict (False for a no-echo
    beam, a range below the device's minimum or above its maximum, a second-echo gap, ...). A range of 0 or a
    non-finite range is a no-echo beam whatever `valid` says. The fusion applies the sensor's configured
    `min_range_m` / `max_range_m` again, so a driver that marks nothing invalid is still safe.
    """

    sensor: str
    ranges_m: np.ndarray
    angles_rad: np.ndarray
    valid: np.ndarray
    stamp_ns: int

    def __post_init__(self) -> None:
        ranges = _frozen(self.ranges_m, np.float64, "ranges_m", self.sensor)
        angles = _frozen(self.angles_rad, np.float64, "angles_rad", self.sensor)
        valid = _frozen(self.valid, np.bool_, "valid", self.sensor)
        if ranges.ndim != 1 or angles.shape != ranges.shape or valid.shape != ranges.shape:
            raise ScanError(f"{self.sensor}: ranges_m {ranges.shape}, angles_rad {angles.shape} and valid "
                            f"{valid.shape} must be 1-D of one length")
        object.__setattr__(self, "ranges_m", ranges)
        object.__setattr__(self, "angles_rad", angles)
        object.__setattr__(self, "valid", valid)
        object.__setattr__(self, "stamp_ns", _stamp(self.stamp_ns, self.sensor))

    @classmethod
    def adopt(cls, sensor: str, ranges_m: np.ndarray, angles_rad: np.ndarray, valid: np.ndarray,
              stamp_ns: int) -> PolarScan:
        """The scan over arrays that already are what the constructor makes of its input (1-D float64, float64
        and bool of one length, read-only, each owning its memory, as a driver's decoder makes them): held as
        they are, without per-field checks or copies. Any other input is checked and copied by the constructor.
        """
        if (_owns_frozen(ranges_m, _FLOAT64) and _owns_frozen(angles_rad, _FLOAT64) and _owns_frozen(valid, _BOOL)
                and ranges_m.ndim == 1 and angles_rad.shape == ranges_m.shape and valid.shape == ranges_m.shape
                and type(stamp_ns) is int):
            return construct(cls, sensor=sensor, ranges_m=ranges_m, angles_rad=angles_rad, valid=valid,
                             stamp_ns=stamp_ns)
        return cls(sensor, ranges_m, angles_rad, valid, stamp_ns)

    def __len__(self) -> int:
        return int(self.ranges_m.shape[0])


@dataclass(frozen=True, eq=False)
class PointScan:
    """One sweep of a multi-layer scanner (LD-MRS): 3D points in the sensor frame.

    `xyz_m` is (N, 3). `flags` holds the LD-MRS point flags (`FLAG_*`; unknown bits are ignored).
    `valid[i]` False marks a point the driver could not use; a point at the sensor's origin (distance 0)
    is a no-echo point whatever `valid` says. `layer` (optional, 0 = lowest) is kept for diagnostics.
    """

    sensor: str
    xyz_m: np.ndarray
    flags: np.ndarray
    valid: np.ndarray
    stamp_ns: int
    layer: np.ndarray | None = None

    def __post_init__(self) -> None:
        xyz = _frozen(self.xyz_m, np.float64, "xyz_m", self.sensor)
        if xyz.ndim != 2 or xyz.shape[1] != 3:
            raise ScanError(f"{self.sensor}: xyz_m must be (N, 3), got {xyz.shape}")
        count = xyz.shape[0]
        flags = _frozen(self.flags, np.uint8, "flags", self.sensor)
        valid = _frozen(self.valid, np.bool_, "valid", self.sensor)
        if flags.shape != (count,) or valid.shape != (count,):
            raise ScanError(f"{self.sensor}: flags {flags.shape} and valid {valid.shape} must be ({count},)")
        object.__setattr__(self, "xyz_m", xyz)
        object.__setattr__(self, "flags", flags)
        object.__setattr__(self, "valid", valid)
        object.__setattr__(self, "stamp_ns", _stamp(self.stamp_ns, self.sensor))
        if self.layer is not None:
            layer = _frozen(self.layer, np.uint8, "layer", self.sensor)
            if layer.shape != (count,):
                raise ScanError(f"{self.sensor}: layer {layer.shape} must be ({count},)")
            object.__setattr__(self, "layer", layer)

    @classmethod
    def adopt(cls, sensor: str, xyz_m: np.ndarray, flags: np.ndarray, valid: np.ndarray, stamp_ns: int,
              layer: np.ndarray | None = None) -> PointScan:
        """The scan over arrays that already are what the constructor makes of its input ((N, 3) float64, then
        uint8, bool and uint8 (or None) of length N, read-only, each owning its memory, as the LD-MRS decoder
        makes them): held as they are, without copies. Any other input is checked and copied by the constructor.
        """
        if (_owns_frozen(xyz_m, _FLOAT64) and _owns_frozen(flags, _UINT8) and _owns_frozen(valid, _BOOL)
                and (layer is None or (_owns_frozen(layer, _UINT8) and layer.shape == flags.shape))
                and xyz_m.ndim == 2 and xyz_m.shape[1] == 3 and flags.shape == (xyz_m.shape[0],)
                and valid.shape == flags.shape and type(stamp_ns) is int):
            return construct(cls, sensor=sensor, xyz_m=xyz_m, flags=flags, valid=valid, stamp_ns=stamp_ns, layer=layer)
        return cls(sensor, xyz_m, flags, valid, stamp_ns, layer)

    def __len__(self) -> int:
        return int(self.xyz_m.shape[0])


Scan = PolarScan | PointScan
"""Either kind of scan; the fusion treats each by its type, whatever the sensor's configured kind."""
