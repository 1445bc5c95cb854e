"""daemon.runtime.scans: a decoded LMS1xx or LD-MRS scan reaches the planner without copies, stamped with its
sweep time."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.runtime.scans import from_received
from drivers.sick.ldmrs.scan import decode_scan as decode_ldmrs
from drivers.sick.ldmrs.scan import make_scan_body as make_ldmrs_body
from drivers.sick.link import ReceivedScan
from drivers.sick.lms.scan import decode_scan, encode_scan, make_scan_telegram
from planner.scans import PointScan, PolarScan


def test_a_decoded_scan_is_adopted_and_stamped_no_later_than_its_arrival() -> None:
    scan = decode_scan(encode_scan(make_scan_telegram([0.0, 1.5, 60.0, 2.0]), "cola-b"), "cola-b")
    for sweep_ns, expected in ((900, 900), (1500, 1000)):
        planner = from_received(ReceivedScan("lms_left", scan, 1000, sweep_ns))
        assert isinstance(planner, PolarScan) and planner.stamp_ns == expected
        assert planner.ranges_m is scan.ranges and planner.angles_rad is scan.angles and planner.valid is scan.valid
        assert planner.valid.tolist() == [False, True, False, True]


def test_anything_but_a_scan_gives_none() -> None:
    assert from_received(ReceivedScan("lms_left", object(), 1, 1)) is None


def test_a_decoded_ldmrs_scan_is_adopted_without_copies_unless_trimmed() -> None:
    body = make_ldmrs_body(scan_number=1, layer=np.array([0, 1, 2]), angle_ticks=np.array([300, 10, -300]),
                           distance_cm=np.array([500, 0, 1200]))
    scan = decode_ldmrs(body)
    planner = from_received(ReceivedScan("ldmrs", scan, 1000, 900))
    assert isinstance(planner, PointScan) and planner.stamp_ns == 900
    assert planner.xyz_m is scan.xyz_m and planner.flags is scan.flags and planner.valid is scan.valid
    assert planner.layer is scan.layer and planner.valid.tolist() == [True, False, True]
    assert not any(a.flags.writeable for a in (scan.xyz_m, scan.flags, scan.valid, scan.layer, scan.echo,
                                              scan.range_m, scan.angle_rad))
    damaged = decode_ldmrs(body[:-10] + bytes(10))  # a zero tail record: trimmed, the arrays are views
    assert damaged.dropped_points == 1
    planner = from_received(ReceivedScan("ldmrs", damaged, 1000, 900))
    assert isinstance(planner, PointScan) and planner.xyz_m is not damaged.xyz_m
    assert np.array_equal(planner.xyz_m, damaged.xyz_m) and planner.layer is not None and len(planner) == 2


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 7), st.integers(-1440, 1440), st.integers(0, 40000), st.integers(0, 255)),
                max_size=40))
def test_an_adopted_ldmrs_scan_equals_the_constructors_copy(points: list[tuple[int, int, int, int]]) -> None:
    """Adopted (healthy scan) or copied (trimmed one), the planner scan holds what the constructor makes."""
    layer, ticks, distance, flags = (np.array(column, dtype=np.int64).reshape(-1) for column in zip(*points)) \
        if points else (np.zeros(0, np.int64),) * 4
    body = make_ldmrs_body(scan_number=3, layer=layer, angle_ticks=ticks, distance_cm=distance, flags=flags)
    scan = decode_ldmrs(body)
    adopted = from_received(ReceivedScan("ldmrs", scan, 50, 40))
    copied = PointScan("ldmrs", scan.xyz_m.copy(), scan.flags.copy(), scan.valid.copy(), 40, scan.layer.copy())
    assert isinstance(adopted, PointScan) and adopted.layer is not None and copied.layer is not None
    np.testing.assert_array_equal(adopted.xyz_m, copied.xyz_m)
    for a, b in ((adopted.flags, copied.flags), (adopted.valid, copied.valid), (adopted.layer, copied.layer)):
        assert a.dtype == b.dtype and np.array_equal(a, b)
    assert adopted.stamp_ns == copied.stamp_ns and not adopted.xyz_m.flags.writeable
