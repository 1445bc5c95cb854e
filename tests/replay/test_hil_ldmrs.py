"""An LD-MRS session recorded through the client's byte tap replays HIL with what the device said about
itself: the emulator takes the recorded beam tilt and identity, so the daemon's LD-MRS driver learns the same
tilt (and computes the same elevations) as on the recorded drive, and decodes the recorded scans."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from replaykit import until

from daemon.core.clock import SystemClock
from daemon.core.config import parse_config
from daemon.recording.format import LidarChannel
from daemon.recording.reader import DriveLog
from daemon.recording.recorder import Recorder
from daemon.replay.hil import HilOptions, HilReplay, can_output_for
from drivers.sick.ldmrs.client import LdmrsClient
from drivers.sick.ldmrs.codec import DeviceStatus
from drivers.sick.ldmrs.emulator import LdmrsEmulator
from ports import free_port

pytestmark = pytest.mark.timeout(60)
TILT_RAD = 0.0123
STATUS = DeviceStatus(firmware_version=0x2811, fpga_version=0x1301, scanner_status=0x030B, temperature_raw=460,
                      serial_year_week=0x1204, serial_counter=7, fpga_date=(0x2012, 0x0101, 0x1000),
                      dsp_date=(0x2012, 0x0101, 0x1100))


async def _record(path: Path, scans: int) -> list[Any]:
    device = LdmrsEmulator(beam_tilt_rad=TILT_RAD, status=STATUS)
    port = await device.start()
    recorder = Recorder(path, lidars=[LidarChannel("ldmrs", "ldmrs", "ldmrs", "127.0.0.1", port)], fsync=False)
    recorder.start()
    got: list[Any] = []
    client = LdmrsClient("127.0.0.1", port, name="ldmrs", clock=SystemClock(), on_scan=got.append,
                         on_bytes=lambda data, at, conn: recorder.record_lidar("ldmrs", data, at, connection=conn))
    client.start()
    try:
        await until(lambda: len(got) >= scans, 10.0, "recorded LD-MRS scans")
    finally:
        await client.stop()
        await device.stop()
        await asyncio.to_thread(recorder.close)
    return got


async def test_the_replayed_ldmrs_tells_the_driver_the_recorded_tilt_and_identity(tmp_path: Path) -> None:
    recorded = await _record(tmp_path / "ldmrs.mcap", scans=8)
    config = parse_config(f"sensors:\n  ldmrs: {{kind: ldmrs, host: 127.0.0.1, port: {free_port()}}}\n"
                          "can: {interface: virtual, channel: hil-ldmrs}\n")
    replay = HilReplay(DriveLog.open(tmp_path / "ldmrs.mcap"), config, HilOptions(), can_output_for(config))
    await replay.start()
    assert not replay.report.notes
    got: list[Any] = []
    sensor = replay.daemon_config().sensors["ldmrs"]
    client = LdmrsClient(str(sensor.host), sensor.port, name="ldmrs", clock=SystemClock(), on_scan=got.append,
                         silence_timeout_s=10.0)  # a stalled loop on a loaded machine must not reconnect
    client.start()
    try:
        result = await asyncio.wait_for(replay.run(), 30)
        await until(lambda: len(got) >= result.scans_held["ldmrs"] + result.scans_sent["ldmrs"] - 1, 2.0,
                    "the replayed scans")
    finally:
        await client.stop()
        await replay.close()
    assert client.beam_tilt_rad == pytest.approx(TILT_RAD, abs=1e-4)
    assert client.device_status is not None and client.device_status.serial_counter == STATUS.serial_counter
    # the scans as recorded: the same points, with the elevations of the same tilt
    last_recorded, last_replayed = recorded[-1].scan, got[-1].scan
    assert np.allclose(last_replayed.xyz_m, last_recorded.xyz_m, atol=1e-6)
