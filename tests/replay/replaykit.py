"""Helpers of the replay tests: small drive logs written here (device telegrams from the project's own
encoders, CAN frames with known payloads at known times), and configurations on free loopback ports."""

from __future__ import annotations

import asyncio
import itertools
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import pytest

from calibration import machine_slowdown
from daemon.core.clock import NS_PER_S
from daemon.core.config import AppConfig, parse_config
from daemon.core.config.loader import dump_config
from daemon.recording.format import CanChannel, LidarChannel
from daemon.recording.writer import DriveLogWriter
from drivers.sick.lms import telegrams as T
from drivers.sick.lms.synthetic import SyntheticScans
from ports import free_port

_channels = itertools.count()
T0_NS = 5_000 * NS_PER_S
"""The synthetic logs' first receive time (a monotonic clock's, as `run --record` writes)."""
LMS_PERIOD_NS = 20_000_000
CAN_PERIOD_NS = 10_000_000
CAN_ID = 0x412


def unique_channel(prefix: str = "replay-test") -> str:
    return f"{prefix}-{next(_channels)}"


def lms_config(*, lms_port: int | None = None, can_channel: str | None = None) -> AppConfig:
    """One LMS1xx on a free loopback port (CoLa-B) and a private virtual CAN channel."""
    return parse_config(f"""
sensors:
  lms_left: {{kind: lms1xx, host: 127.0.0.1, protocol: cola-b, port: {lms_port or free_port()}}}
can: {{interface: virtual, channel: {can_channel or unique_channel()}}}
daemon: {{trigger: lms_left}}
""")


@dataclass
class SyntheticLog:
    path: Path
    config: AppConfig
    scans: list[Any]
    """The ScanTelegrams written, in order."""
    scan_ns: list[int]
    can_ns: list[int]
    """Receive times of the CAN frames; frame k carries `k.to_bytes(4, "little")`."""


def write_synthetic_log(path: Path, config: AppConfig, *, seconds: float = 1.0, bus: str | None = None,
                        split: int = 3) -> SyntheticLog:
    """`seconds` of 50 Hz LMS scans (each telegram written in `split` reads) and 100 Hz CAN frames."""
    sensor = config.sensors["lms_left"]
    bus = bus or str(config.can.channel)
    writer = DriveLogWriter(path, lidars=[LidarChannel("lms_left", "cola-b", "lms1xx", str(sensor.host),
                                                       sensor.effective_port)],
                            can_buses=[CanChannel(bus, "virtual", bus)], config_yaml=dump_config(config),
                            fsync=False)
    source = SyntheticScans()
    scans, scan_ns, can_ns = [], [], []
    events: list[tuple[int, str, int]] = []
    for k in range(int(seconds * NS_PER_S // LMS_PERIOD_NS)):
        events.append((T0_NS + k * LMS_PERIOD_NS + 3_000_000, "lms", k))
    for k in range(int(seconds * NS_PER_S // CAN_PERIOD_NS)):
        events.append((T0_NS + k * CAN_PERIOD_NS, "can", k))
    for at, kind, k in sorted(events):
        if kind == "lms":
            scan = source.next_scan(at)
            data = T.encode_telegram(scan, "cola-b")
            step = max(1, len(data) // split)
            for start in range(0, len(data), step):
                writer.write_lidar("lms_left", data[start:start + step], at + start, connection=1)
            scans.append(scan)
            scan_ns.append(at + len(data) - 1)
        else:
            msg = can.Message(arbitration_id=CAN_ID, data=k.to_bytes(4, "little"), is_extended_id=False)
            writer.write_can(bus, msg, at)
            can_ns.append(at)
    writer.close()
    return SyntheticLog(path, config, scans, scan_ns, can_ns)


async def until(predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Poll `predicate` until true; fail after `timeout_s` scaled by the machine's slowdown."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s * machine_slowdown()
    while not predicate():
        if loop.time() > deadline:
            pytest.fail(f"{what}: not within {timeout_s:g} s (x{machine_slowdown():.1f})", pytrace=False)
        await asyncio.sleep(0.01)
