"""The one place where the drivers' scans become the planner's.

The planner never imports a driver and the drivers never import the planner (the import contracts in
pyproject.toml say so); the runtime knows both and converts here, once per received scan.
"""

from __future__ import annotations

from drivers.sick.ldmrs.scan import LdmrsScan
from drivers.sick.link import ReceivedScan
from drivers.sick.lms.scan import LmsScan
from planner.scans import PointScan, PolarScan, Scan


def planner_scan(sensor: str, scan: LmsScan | LdmrsScan, stamp_ns: int) -> Scan:
    """`scan` as the planner takes it: an LMS1xx sweep as a `PolarScan`, an LD-MRS sweep as a `PointScan`."""
    if isinstance(scan, LmsScan):
        return PolarScan.adopt(sensor, scan.ranges, scan.angles, scan.valid, stamp_ns)  # read-only from the decoder
    return PointScan.adopt(sensor, scan.xyz_m, scan.flags, scan.valid, stamp_ns, scan.layer)  # read-only too


def from_received(received: ReceivedScan[object]) -> Scan | None:
    """The planner scan of a driver's delivery, stamped with its sweep time; None for anything but a scan."""
    scan = received.scan
    if not isinstance(scan, (LmsScan, LdmrsScan)):
        return None
    # The sweep time places the points in time (motion compensation); a mapping that puts the sweep after its
    # own arrival is wrong, so the receive time bounds it.
    return planner_scan(received.sensor, scan, min(received.sweep_ns, received.recv_ns))
