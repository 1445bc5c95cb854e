"""daemon.runtime.scans: a decoded LMS1xx scan reaches the planner without copies, stamped with its sweep time."""

from __future__ import annotations

from daemon.runtime.scans import from_received
from drivers.sick.link import ReceivedScan
from drivers.sick.lms.scan import decode_scan, encode_scan, make_scan_telegram
from planner.scans import PolarScan


def test_a_decoded_scan_is_adopted_and_stamped_no_later_than_its_arrival() -> None:
    scan = decode_scan(encode_scan(make_scan_telegram([0.0, 1.5, 60.0, 2.0]), "cola-b"), "cola-b")
    for sweep_ns, expected in ((900, 900), (1500, 1000)):
        planner = from_received(ReceivedScan("lms_left", scan, 1000, sweep_ns))
        assert isinstance(planner, PolarScan) and planner.stamp_ns == expected
        assert planner.ranges_m is scan.ranges and planner.angles_rad is scan.angles and planner.valid is scan.valid
        assert planner.valid.tolist() == [False, True, False, True]


def test_anything_but_a_scan_gives_none() -> None:
    assert from_received(ReceivedScan("lms_left", object(), 1, 1)) is None
