"""HIL replay of a drive log's CAN frames onto a real SocketCAN vcan interface, read back by the daemon's
unchanged CAN driver (kernel filters, broadcast decode): every frame in order with its data, and the speed,
steering and gear the frames say. Runs where the kernel has vcan, and in CI inside the qemu VM
(tests/harness/test_socketcan_vm.py): a short log of three ids at a rate scaled down with the machine's slowdown,
freshness limits and waits scaled up alike, and light imports only (no numba, no hypothesis)."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import pytest

from calibration import machine_slowdown
from daemon.core.config import parse_config
from daemon.core.config.schema import Freshness, Vehicle
from daemon.recording.format import CanChannel
from daemon.recording.reader import DriveLog
from daemon.recording.writer import DriveLogWriter
from daemon.replay.hil import HilOptions, HilReplay, can_output_for
from drivers.obd2 import dbc
from drivers.obd2.dbc import load_dbc
from drivers.obd2.driver import CanDriver
from drivers.obd2.emulator.broadcaster import ImievBroadcaster
from drivers.obd2.motion import MotionSample, ScriptedMotion
from drivers.obd2.state import Gear

SLOWDOWN = machine_slowdown()
PERIOD_SCALE = max(1.0, SLOWDOWN / 4)
"""The broadcast of the log, slowed with the machine (under TCG the event loop cannot keep the car's rate)."""
FRESHNESS = Freshness(speed_s=min(5.0, 0.5 * PERIOD_SCALE), steering_s=min(5.0, 0.5 * PERIOD_SCALE),
                      gear_s=min(5.0, 0.5 * PERIOD_SCALE))
SECONDS = 0.6 * PERIOD_SCALE
IDS = frozenset({dbc.STEERING_ID, dbc.SPEED_FINE_ID, dbc.GEAR_ID})
SPEED_MPS, STEERING_WHEEL_DEG = 3.0, -30.0
pytestmark = [pytest.mark.vcan, pytest.mark.timeout(60 + 30 * SLOWDOWN)]


def _write_log(path: Path, bus: str) -> list[tuple[int, bytes]]:
    motion = ScriptedMotion([(0.0, MotionSample(SPEED_MPS, math.radians(STEERING_WHEEL_DEG), Gear.D))])
    broadcaster = ImievBroadcaster(load_dbc(dbc.default_dbc_path()), motion, frame_ids=IDS,
                                   period_scale=PERIOD_SCALE)
    writer = DriveLogWriter(path, can_buses=[CanChannel(bus, "socketcan", bus)], fsync=False)
    written = []
    for ms in range(int(SECONDS * 1000)):
        now = 1_000_000_000 + ms * 1_000_000
        for msg in broadcaster.due(now):
            writer.write_can(bus, msg, now)
            written.append((msg.arbitration_id, bytes(msg.data)))
    writer.close()
    return written


async def test_replayed_frames_reach_the_can_driver_over_vcan(vcan_channel: str, tmp_path: Path) -> None:
    config = parse_config(f"can: {{interface: socketcan, channel: {vcan_channel}, listen_only: true}}\n"
                          "sensors: {}\n")
    written = _write_log(tmp_path / "drive.mcap", vcan_channel)
    replay = HilReplay(DriveLog.open(tmp_path / "drive.mcap"), config, HilOptions(), can_output_for(config))
    assert replay.daemon_config().can.channel == vcan_channel
    got: list[tuple[int, bytes]] = []
    await replay.start()
    try:
        async with CanDriver(config.can, Vehicle(steering_ratio=15.0), FRESHNESS,
                             on_frame=lambda msg, _: got.append((msg.arbitration_id, bytes(msg.data)))) as driver:
            result = await asyncio.wait_for(replay.run(), 30 * SLOWDOWN)
            deadline = asyncio.get_running_loop().time() + 2 * SLOWDOWN
            while len(got) < len(written) and asyncio.get_running_loop().time() < deadline:
                await asyncio.sleep(0.02)
            state = driver.state()
    finally:
        await replay.close()
    assert result.can_frames == len(written) > 10
    assert got == written
    assert state.speed.value == pytest.approx(SPEED_MPS, abs=0.05)
    assert state.steering_wheel_angle.value == pytest.approx(math.radians(STEERING_WHEEL_DEG), abs=math.radians(1.0))
    assert state.gear.value is Gear.D
