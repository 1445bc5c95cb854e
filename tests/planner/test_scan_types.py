"""PolarScan, PointScan: the constructor checks and freezes what it is given; `adopt` holds arrays that are frozen
already."""

from __future__ import annotations

import numpy as np
import pytest

from planner.errors import ScanError
from planner.scans import PointScan, PolarScan


def frozen(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array


def test_adopt_holds_frozen_arrays_without_copies() -> None:
    ranges, angles = frozen(np.array([1.0, 2.0, 3.0])), frozen(np.array([-1.0, 0.0, 1.0]))
    valid = frozen(np.array([True, False, True]))
    scan = PolarScan.adopt("lms", ranges, angles, valid, 42)
    assert scan.ranges_m is ranges and scan.angles_rad is angles and scan.valid is valid
    assert (scan.sensor, scan.stamp_ns, len(scan)) == ("lms", 42, 3)


def test_adopt_copies_and_freezes_writable_arrays_as_the_constructor_does() -> None:
    ranges, angles, valid = np.array([1.0, 2.0]), np.array([0.0, 0.1]), np.array([True, True])
    scan = PolarScan.adopt("lms", ranges, angles, valid, 1)
    ranges[0] = 9.0  # the caller's array stays theirs: writable, and not the scan's
    assert ranges.flags.writeable and scan.ranges_m[0] == 1.0 and scan.ranges_m is not ranges
    assert not (scan.ranges_m.flags.writeable or scan.angles_rad.flags.writeable or scan.valid.flags.writeable)


def test_adopt_copies_a_read_only_view_of_a_writable_array() -> None:
    base = np.array([1.0, 2.0, 3.0])
    view = base[:]
    view.flags.writeable = False
    scan = PolarScan.adopt("lms", view, frozen(np.zeros(3)), frozen(np.ones(3, bool)), 0)
    base[0] = 7.0
    assert scan.ranges_m[0] == 1.0


@pytest.mark.parametrize("case", ["shape", "dtype", "stamp"])
def test_adopt_checks_what_it_cannot_hold(case: str) -> None:
    ranges, angles, valid = frozen(np.ones(3)), frozen(np.zeros(3)), frozen(np.ones(3, bool))
    if case == "shape":
        with pytest.raises(ScanError, match="one length"):
            PolarScan.adopt("lms", ranges, frozen(np.zeros(2)), valid, 0)
    elif case == "dtype":
        scan = PolarScan.adopt("lms", frozen(np.ones(3, np.float32)), angles, valid, 0)
        assert scan.ranges_m.dtype == np.float64
    else:
        assert PolarScan.adopt("lms", ranges, angles, valid, np.int64(5)).stamp_ns == 5
        with pytest.raises(ScanError, match="stamp_ns"):
            PolarScan.adopt("lms", ranges, angles, valid, "soon")  # type: ignore[arg-type]


def point_arrays(n: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    xyz = frozen(np.arange(3.0 * n).reshape(n, 3).copy())
    return xyz, frozen(np.zeros(n, np.uint8)), frozen(np.ones(n, bool)), frozen(np.arange(n, dtype=np.uint8))


def test_point_scan_adopt_holds_frozen_arrays_without_copies() -> None:
    xyz, flags, valid, layer = point_arrays()
    scan = PointScan.adopt("ldmrs", xyz, flags, valid, 7, layer)
    assert scan.xyz_m is xyz and scan.flags is flags and scan.valid is valid and scan.layer is layer
    assert (scan.sensor, scan.stamp_ns, len(scan)) == ("ldmrs", 7, 3)
    assert PointScan.adopt("ldmrs", xyz, flags, valid, 7).layer is None


def test_point_scan_adopt_copies_writable_arrays_and_views() -> None:
    xyz, flags, valid, layer = point_arrays()
    mine = np.zeros(3, np.uint8)
    scan = PointScan.adopt("ldmrs", xyz, mine, valid, 0, layer)
    mine[0] = 5
    assert scan.flags[0] == 0 and mine.flags.writeable and not scan.flags.flags.writeable
    base = np.arange(3, dtype=np.uint8)
    view = base[:]
    view.flags.writeable = False
    scan = PointScan.adopt("ldmrs", xyz, flags, valid, 0, view)
    base[0] = 9
    assert scan.layer is not None and scan.layer[0] == 0


@pytest.mark.parametrize("case", ["xyz", "flags", "layer", "dtype", "stamp"])
def test_point_scan_adopt_checks_what_it_cannot_hold(case: str) -> None:
    xyz, flags, valid, _ = point_arrays()
    if case == "xyz":
        with pytest.raises(ScanError, match=r"\(N, 3\)"):
            PointScan.adopt("ldmrs", frozen(np.zeros((3, 2))), flags, valid, 0)
    elif case == "flags":
        with pytest.raises(ScanError, match="must be"):
            PointScan.adopt("ldmrs", xyz, frozen(np.zeros(2, np.uint8)), valid, 0)
    elif case == "layer":
        with pytest.raises(ScanError, match="layer"):
            PointScan.adopt("ldmrs", xyz, flags, valid, 0, frozen(np.zeros(4, np.uint8)))
    elif case == "dtype":
        scan = PointScan.adopt("ldmrs", xyz, frozen(np.zeros(3, np.int64)), valid, 0)
        assert scan.flags.dtype == np.uint8
    else:
        assert PointScan.adopt("ldmrs", xyz, flags, valid, np.int64(5)).stamp_ns == 5
        with pytest.raises(ScanError, match="stamp_ns"):
            PointScan.adopt("ldmrs", xyz, flags, valid, "soon")  # type: ignore[arg-type]
