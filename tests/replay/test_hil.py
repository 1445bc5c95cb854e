"""HIL replay of a drive log written here: the recorded scans served by the LMS emulator to the daemon's own
LMS1xx driver over TCP, the CAN frames played onto a python-can bus (virtual in-process, or served over
socketcand on loopback) at their recorded times or a speed factor; window, loop, pause, set-up errors.

Timing is checked from below exactly (nothing plays before its instant, less the player's batching of
frames due within `BATCH_NS`) and from above only loosely: the median lateness, with a bound scaled by the
machine's slowdown (the event loop's wake-ups are late under load, never early, and one stall of the loop
delays a run of frames together)."""

from __future__ import annotations

import asyncio
import contextlib
import os
import statistics
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
from replaykit import CAN_ID, SyntheticLog, lms_config, unique_channel, until

from calibration import machine_slowdown
from daemon.core.clock import NS_PER_S, SystemClock
from daemon.recording.reader import DriveLog
from daemon.replay.control import PlayControl, terminal_keys
from daemon.replay.errors import ReplaySetupError
from daemon.replay.hil import BATCH_NS, HilOptions, HilReplay, can_output_for, run_hil_command
from daemon.replay.progress import status_text
from drivers.sick.clients import client_for

pytestmark = pytest.mark.timeout(60)
LATE_S = 0.25
"""How late a frame may play, at most (times the machine's slowdown): a loose upper bound, see the module."""


class Frames(can.Listener):
    """Every frame of a bus with the host monotonic time it arrived."""

    def __init__(self) -> None:
        self.got: list[tuple[int, can.Message]] = []
        self.clock = SystemClock()

    def on_message_received(self, msg: can.Message) -> None:
        self.got.append((self.clock.monotonic_ns(), msg))

    def indices(self) -> list[int]:
        return [int.from_bytes(msg.data, "little") for _, msg in self.got if msg.arbitration_id == CAN_ID]


@contextlib.asynccontextmanager
async def replaying(log: SyntheticLog, options: HilOptions, *, client: bool = True,
                    **output: Any) -> AsyncIterator[tuple[HilReplay, Frames, list[Any]]]:
    """The replay started, a bus reader on its output, and the daemon's LMS driver on its emulator."""
    config = lms_config(can_channel=str(log.config.can.channel))
    replay = HilReplay(DriveLog.open(log.path), config, options, can_output_for(config, **output))
    await replay.start()
    daemon_config = replay.daemon_config()
    frames = Frames()
    bus = can.Bus(interface="virtual", channel=str(daemon_config.can.channel)) if not output else None
    notifier = can.Notifier(bus, [frames], timeout=0.05) if bus is not None else None
    scans: list[Any] = []
    # a long silence limit: an event loop stalled on a loaded machine (a collection, a busy neighbour) makes
    # the emulator skip scans (counted), but must not make the driver reconnect and miss the ones after it
    sensor = daemon_config.sensors["lms_left"].model_copy(update={"silence_timeout_s": 10.0})
    link = client_for("lms_left", sensor, clock=SystemClock(), on_scan=scans.append) if client else None
    if link is not None:
        link.start()
    try:
        yield replay, frames, scans
    finally:
        if link is not None:
            await link.stop()
        if notifier is not None:
            notifier.stop()
        if bus is not None:
            bus.shutdown()
        await replay.close()


async def test_the_driver_gets_every_recorded_scan_and_the_bus_every_frame_at_its_time(synthetic_log: Any) -> None:
    log = synthetic_log(seconds=1.0)
    async with replaying(log, HilOptions()) as (replay, frames, scans):
        report = await asyncio.wait_for(replay.run(), 30 * machine_slowdown())
        held, sent = report.scans_held["lms_left"], report.scans_sent["lms_left"]
        await until(lambda: len(scans) == held + sent, 2.0, "the last scans")
        origin = replay.started_ns
    # a scan is skipped only when its emulator woke after the next one was due (a stalled event loop)
    skipped = report.scans_skipped["lms_left"]
    assert sent + skipped == len(log.scans) and skipped <= 0.05 * len(log.scans)
    # while the driver's start-up ran, the emulator sent the drive's first scan at the device's period
    assert all(np.array_equal(s.scan.telegram.channel("DIST1").values, log.scans[0].channel("DIST1").values)
               for s in scans[:held])
    scans = scans[held:]
    assert report.can_frames == len(log.can_ns) == len(frames.got)
    assert frames.indices() == list(range(len(log.can_ns)))
    late = []
    for (got_ns, _), recorded_ns in zip(frames.got, log.can_ns, strict=True):
        due_ns = origin + recorded_ns - log.can_ns[0]
        assert got_ns >= due_ns - BATCH_NS
        late.append(got_ns - due_ns)
    assert statistics.median(late) <= LATE_S * machine_slowdown() * NS_PER_S
    # the scans as recorded (ranges), in order, restamped by the emulator as a device stamps them
    wanted = iter(scan.channel("DIST1").values for scan in log.scans)
    assert all(any(np.array_equal(s.scan.telegram.channel("DIST1").values, w) for w in wanted) for s in scans)
    counters = [s.scan.telegram.header.scan_counter for s in scans]
    assert counters == list(range(counters[0], counters[0] + len(counters)))


async def test_a_speed_factor_plays_the_frames_that_much_sooner(synthetic_log: Any) -> None:
    log = synthetic_log(seconds=1.0)
    async with replaying(log, HilOptions(speed=4.0, wait=False), client=False) as (replay, frames, _):
        await asyncio.wait_for(replay.run(), 30 * machine_slowdown())
        origin = replay.started_ns
    assert frames.indices() == list(range(len(log.can_ns)))
    for (got_ns, _), recorded_ns in zip(frames.got, log.can_ns, strict=True):
        due_ns = origin + (recorded_ns - log.can_ns[0]) // 4
        assert due_ns - BATCH_NS <= got_ns <= due_ns + LATE_S * machine_slowdown() * NS_PER_S


async def test_a_window_plays_only_its_frames_and_loops_until_stopped(synthetic_log: Any) -> None:
    log = synthetic_log(seconds=1.0)
    options = HilOptions(start_s=0.2, end_s=0.5, loop=True, speed=2.0)
    stop = asyncio.Event()
    async with replaying(log, options) as (replay, frames, scans):
        task = asyncio.create_task(replay.run(stop))
        await until(lambda: len(frames.got) >= 3 * 30, 10.0, "three passes")
        stop.set()
        report = await asyncio.wait_for(task, 5 * machine_slowdown())
    window = list(range(20, 50))  # frames at 0.20 .. 0.49 s
    indices = frames.indices()
    assert indices[:90] == window * 3
    assert report.loops >= 2
    assert report.scans_sent["lms_left"] >= 2 * 15 and len(scans) >= 2 * 15


async def test_pause_holds_the_frames_and_resume_plays_on_from_where_it_stood(synthetic_log: Any) -> None:
    log = synthetic_log(seconds=1.0)
    async with replaying(log, HilOptions(wait=False), client=False) as (replay, frames, _):
        task = asyncio.create_task(replay.run())
        await until(lambda: len(frames.got) >= 20, 5.0, "frames")
        replay.control.pause()
        await asyncio.sleep(0.05)  # what was due at the pause may still be in flight
        held = len(frames.got)
        position = replay.progress()[0]
        await asyncio.sleep(0.3)
        assert len(frames.got) == held and replay.progress()[0] == position
        resumed_ns = SystemClock().monotonic_ns()
        replay.control.resume()
        await asyncio.wait_for(task, 30 * machine_slowdown())
    assert frames.indices() == list(range(len(log.can_ns)))
    after = [at for at, _ in frames.got[held:]]
    assert after and min(after) >= resumed_ns


async def test_a_daemon_in_another_process_reads_the_bus_over_socketcand(synthetic_log: Any) -> None:
    log = synthetic_log(seconds=0.5)
    options = HilOptions(serve_socketcand=("127.0.0.1", 0))
    async with replaying(log, options, serve=("127.0.0.1", 0)) as (replay, _, _):
        daemon_can = replay.daemon_config().can
        assert daemon_can.interface == "socketcand" and str(daemon_can.host) == "127.0.0.1"
        assert daemon_can.port == replay.socketcand_port
        # python-can's own client (what the daemon's driver opens), in a thread: its connect blocks
        bus = await asyncio.to_thread(can.Bus, interface="socketcand", host="127.0.0.1",
                                      port=daemon_can.port, channel=daemon_can.channel)
        got: list[can.Message] = []

        def read() -> None:
            while (msg := bus.recv(timeout=1.0 * machine_slowdown())) is not None:
                got.append(msg)
                if len(got) == len(log.can_ns):
                    return

        try:
            task = asyncio.create_task(replay.run())
            await asyncio.wait_for(asyncio.gather(task, asyncio.to_thread(read)), 30 * machine_slowdown())
        finally:
            bus.shutdown()
    assert [int.from_bytes(m.data, "little") for m in got] == list(range(len(log.can_ns)))


async def test_replay_refuses_buses_and_addresses_it_must_not_write_to(synthetic_log: Any) -> None:
    config = lms_config()
    with pytest.raises(ReplaySetupError, match="vcan"):
        can_output_for(config, interface="socketcan", channel="can0")
    with pytest.raises(ReplaySetupError, match="loopback"):
        can_output_for(config, serve=("192.168.0.10", 29536))
    with pytest.raises(ReplaySetupError, match="socketcan"):
        can_output_for(config, interface="pcan", channel="PCAN_USBBUS1")
    assert can_output_for(config, interface="socketcan", channel="vcan0").channel == "vcan0"
    log = synthetic_log(seconds=0.2)
    with pytest.raises(ReplaySetupError, match="--bus nope"):
        HilReplay(DriveLog.open(log.path), config, HilOptions(can_bus="nope"), can_output_for(config))


async def test_a_sensor_away_from_loopback_is_served_on_loopback_and_the_daemon_sent_there(tmp_path: Path,
                                                                                         synthetic_log: Any) -> None:
    from daemon.core.config import parse_config

    car = parse_config(f"""
sensors:
  lms_left: {{kind: lms1xx, host: 192.168.0.231, protocol: cola-b, port: 2112}}
  lms_right: {{kind: lms1xx, host: 192.168.0.232, protocol: cola-b, port: 2112}}
can: {{interface: virtual, channel: {unique_channel()}}}
""")
    log = synthetic_log(seconds=0.2, config=car)
    replay = HilReplay(DriveLog.open(log.path), car, HilOptions(), can_output_for(car))
    await replay.start()
    try:
        daemon = replay.daemon_config()
    finally:
        await replay.close()
    assert str(daemon.sensors["lms_left"].host) == "127.0.0.1" and daemon.sensors["lms_left"].port == \
        replay.ports["lms_left"] != 2112
    assert not daemon.sensors["lms_right"].enabled  # not in the log: never sent to the car's network
    assert any("lms_right" in note for note in replay.report.notes)


async def test_the_command_plays_a_log_and_says_why_it_cannot(synthetic_log: Any, tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    assert await run_hil_command(tmp_path / "missing.mcap", None, HilOptions(), progress=False) == 2
    assert "missing.mcap" in capsys.readouterr().err
    log = synthetic_log(seconds=0.3)
    seen: dict[str, Any] = {}
    out = tmp_path / "daemon.yaml"

    def ready(replay: HilReplay, path: Path) -> None:
        seen["path"] = path
        seen["port"] = replay.ports["lms_left"]

    code = await run_hil_command(log.path, None, HilOptions(wait=False, daemon_config_out=out), progress=False,
                                 on_ready=ready)
    err = capsys.readouterr().err
    assert code == 0 and seen["path"] == out and f"atlascar2 run --config {out}" in err
    assert f"lms_left on 127.0.0.1:{seen['port']}" in err and "30 CAN frames" in err
    assert "exists in this process only" in err  # a virtual bus: the daemon of another process reads nothing
    from daemon.core.config import load_config

    assert load_config(out).sensors["lms_left"].port == seen["port"]


async def test_keys_on_a_terminal_pause_and_stop_and_nothing_happens_without_one() -> None:
    control, stop = PlayControl(), asyncio.Event()
    read_end, write_end = os.pipe()
    with os.fdopen(read_end) as pipe, terminal_keys(control, stop, pipe) as active:
        assert active is False  # a pipe is no terminal
    os.close(write_end)
    leader, follower = os.openpty()
    try:
        with os.fdopen(follower, closefd=False) as tty, terminal_keys(control, stop, tty) as active:
            assert active
            os.write(leader, b" ")
            await until(lambda: control.paused, 2.0, "paused by the space bar")
            os.write(leader, b"p")
            await until(lambda: not control.paused, 2.0, "resumed by p")
            os.write(leader, b"q")
            await until(stop.is_set, 2.0, "stopped by q")
    finally:
        os.close(leader)
        os.close(follower)


def test_the_progress_text_shows_elapsed_total_eta_and_the_pause() -> None:
    assert status_text(12.0, 60.0, 0, False, 1.0, False) == "00:12 / 01:00  ETA 00:48  x1"
    assert status_text(12.0, 60.0, 0, False, 2.0, False) == "00:12 / 01:00  ETA 00:24  x2"
    assert status_text(12.0, 60.0, 0, True, 1.0, False).startswith("00:12 / 01:00  paused")
    assert status_text(3725.0, 7200.0, 2, False, 1.0, True) == "1:02:05 / 2:00:00  pass 3  x1"
