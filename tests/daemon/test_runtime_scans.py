"""daemon.runtime.scans: a decoded LMS1xx or LD-MRS scan reaches the planner without copies, stamped with its
sweep time."""

from __future__ import annotations

import numpy as np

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
