"""The real LMS111 capture (../shared/data/sick, a Wireshark JSON export of a CoLa-B session) imported as a
drive log and replayed HIL: the LMS emulator serves its scans to the daemon's unchanged LMS1xx driver, which
decodes every one of them, ranges as captured, in order (skipped with the reason printed where the capture is
absent)."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from replaykit import lms_config, until

from calibration import machine_slowdown
from daemon.core.clock import SystemClock
from daemon.recording.importers import import_file
from daemon.recording.reader import DriveLog
from daemon.replay.hil import HilOptions, HilReplay, can_output_for
from drivers.sick.clients import client_for
from drivers.sick.lms.synthetic import read_capture

pytestmark = [pytest.mark.shared_data, pytest.mark.timeout(60)]
SPEED = 2.0
"""The capture lasts 4.9 s: played twice as fast (its scans then come every 14 ms, well within the driver)."""


async def test_the_real_lms111_capture_replays_through_the_emulator_into_the_daemons_driver(
        tmp_path: Path, shared_data: Callable[[str], Path]) -> None:
    capture = shared_data("sick/lms111_colab_20210302.json")
    captured = read_capture(capture)
    config = lms_config()
    log_path = tmp_path / "lms111.mcap"
    report = import_file(capture, log_path, config=config, sensor="lms_left")
    assert report.damage is None
    replay = HilReplay(DriveLog.open(log_path), config, HilOptions(speed=SPEED), can_output_for(config))
    await replay.start()
    scans: list[Any] = []
    # a long silence limit: a stalled event loop (a loaded machine) skips scans, counted, but no reconnect
    sensor = replay.daemon_config().sensors["lms_left"].model_copy(update={"silence_timeout_s": 10.0})
    link = client_for("lms_left", sensor, clock=SystemClock(), on_scan=scans.append)
    link.start()
    try:
        result = await asyncio.wait_for(replay.run(), 30 * machine_slowdown())
        held = result.scans_held["lms_left"]
        sent = result.scans_sent["lms_left"]
        await until(lambda: len(scans) >= held + sent, 2.0, "the capture's last scans decoded")
    finally:
        await link.stop()
        await replay.close()
    assert sent + result.scans_skipped["lms_left"] == len(captured) == 175
    assert result.scans_skipped["lms_left"] <= 0.05 * len(captured), "the emulator woke too late (a loaded machine)"
    decoded = [s.scan.telegram.channel("DIST1").values for s in scans[held:]]
    assert len(decoded) == sent
    # in capture order; a scan skipped on a late wake-up is the only gap allowed
    wanted = iter(scan.channel("DIST1").values for scan in captured)
    assert all(any(np.array_equal(got, want) for want in wanted) for got in decoded)
    assert all(s.scan.header.serial_number == 18090362 for s in scans)  # the emulator's, as a device stamps
