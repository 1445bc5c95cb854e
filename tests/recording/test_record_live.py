"""Recording from live traffic: `atlascar2 record` against the emulators on loopback (and SIGKILLed mid-run),
the daemon's `run --record` tap with a disk that fills up, rotation from the `recording:` section.

The lidar emulators run in this process (`EmulatedCar`); the ECU emulator is on a python-can `virtual` bus,
which does not cross processes, so the `record` process sees the lidars only, while in-process sessions see
the CAN frames too.
"""

from __future__ import annotations

import asyncio
import errno
import json
import os
import re
import signal
import subprocess
import sys
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

from calibration import machine_slowdown
from daemon.core.clock import SystemClock
from daemon.core.config import load_config
from daemon.core.config.schema import AppConfig
from daemon.recording.format import CanFrame, LidarChunk
from daemon.recording.reader import DriveLog
from daemon.recording.recorder import RecorderState
from daemon.service.record import RecordSession
from daemon.service.recording import record_path
from ports import free_port
from sim.rig import EmulatedCar, Scenario

ROOT = Path(__file__).resolve().parents[2]


def _config_file(tmp_path: Path, **recording: Any) -> Path:
    settings = yaml.safe_load((ROOT / "config" / "loopback.yaml").read_text())
    for sensor in settings["sensors"].values():
        sensor["port"] = free_port()
    settings["can"].update(channel=f"record-test-{os.getpid()}-{free_port()}", dbc=str(ROOT / "config" / "imiev.dbc"))
    settings["zenoh"]["listen"] = [f"tcp/127.0.0.1:{free_port()}"]
    settings["recording"] = {"fsync": False, **recording}
    path = tmp_path / "record.yaml"
    path.write_text(yaml.safe_dump(settings))
    return path


async def _session(config: AppConfig, path: Path, enough: Callable[[RecordSession], bool]) -> Any:
    """Record the emulated car until `enough(session)` (bounded: a loaded machine may first load kernels)."""
    clock = SystemClock()
    rig = EmulatedCar(config, Scenario(faults=()), clock)
    await rig.start()
    rig.go(clock.monotonic_ns())
    session = RecordSession(config, path, clock=clock, config_source="record.yaml")
    task = asyncio.create_task(session.run())
    try:
        deadline = asyncio.get_running_loop().time() + 60 * machine_slowdown()
        while not enough(session) and not task.done():
            assert asyncio.get_running_loop().time() < deadline, f"not enough recorded: {session.line(0)}"
            await asyncio.sleep(0.05)
    finally:
        session.request_stop()
        status = await asyncio.wait_for(task, 30)
        await rig.stop()
    return session, status


def _scans(count: int) -> Callable[[RecordSession], bool]:
    return lambda session: bool(session.links) and all(session.scans[name] >= count for name in session.links)


async def test_a_record_session_keeps_every_lidar_byte_and_can_frame_with_the_config(tmp_path: Path) -> None:
    config = load_config(_config_file(tmp_path))
    session, status = await _session(config, tmp_path / "drive.mcap", _scans(20))
    assert status.state is RecorderState.STOPPED and status.dropped == 0
    log = DriveLog.open(tmp_path / "drive.mcap", strict=True)
    assert set(log.lidars()) == set(config.enabled_sensors)
    counts = log.message_counts()
    for name in config.enabled_sensors:
        assert counts[f"/lidar/{name}/rx"] > 3, counts
        assert session.scans[name] >= 20
    frames = [m for m in log.messages() if isinstance(m, CanFrame)]
    assert len(frames) > 50  # the ECU emulator broadcasts at 100 Hz and more
    assert load_config(_config_file(tmp_path)).recording == config.recording
    assert "recording:" in (log.config_yaml or "")
    assert log.metadata["atlascar2.config"]["source"] == "record.yaml"
    # an LMS start-up is recorded: the first bytes of a CoLa-B connection are replies, not scans
    first = next(m for m in log.messages(topics=["/lidar/lms_left/rx"]) if isinstance(m, LidarChunk))
    assert first.data.startswith(b"\x02\x02\x02\x02") and b"sSN" not in first.data[:20]
    # what `record` wrote replays fast to decisions: each start-up run again from its recorded replies
    from daemon.replay.fast import FastReplay

    result = FastReplay(log, config).run()
    assert result.decisions > 20 and not result.failed_startups, result.summary()
    assert all(count == 1 for count in result.startups.values()), result.startups


async def test_rotation_by_duration_from_the_recording_section(tmp_path: Path) -> None:
    config = load_config(_config_file(tmp_path, max_file_s=0.5, chunk_interval_s=0.1))
    _, status = await _session(config, tmp_path / "drive.mcap",
                               lambda session: len(session.tap.status().files) >= 4)
    assert status.state is RecorderState.STOPPED
    assert len(status.files) >= 3
    assert status.files[1].name == "drive_001.mcap"
    log = DriveLog.open(tmp_path, strict=True)  # the directory: every file, merged by time
    assert len(log.files) == len(status.files)
    times = [m.recv_ns for m in log.messages()]
    assert times == sorted(times) and len(times) == status.messages
    for file in log.files:  # each file complete in itself: every sensor and the bus declared
        assert {info.topic for info in file.channels.values()} >= {f"/lidar/{n}/rx" for n in config.enabled_sensors}


def test_record_paths_never_reuse_a_name(tmp_path: Path) -> None:
    wall = 1_797_446_986_524_328_879
    first = record_path(tmp_path, wall)
    assert first.name == "atlascar2_20261216T184946Z.mcap"
    first.write_bytes(b"")
    assert record_path(tmp_path, wall).name == "atlascar2_20261216T184946Z-2.mcap"


@pytest.mark.timeout(180)
async def test_sigkill_of_the_record_process_leaves_all_but_the_last_chunk(tmp_path: Path) -> None:
    path = _config_file(tmp_path, chunk_interval_s=0.2, fsync=True)
    config = load_config(path)
    out = tmp_path / "drive.mcap"
    clock = SystemClock()
    rig = EmulatedCar(config, Scenario(faults=()), clock)
    await rig.start()
    rig.go(clock.monotonic_ns())
    proc = subprocess.Popen([sys.executable, "-m", "daemon.cli", "record", "-o", str(out), "--config", str(path)],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"))
    durable: list[int] = []
    try:
        assert proc.stderr is not None
        deadline = asyncio.get_running_loop().time() + 90 * machine_slowdown()
        while len([d for d in durable if d > 0]) < 3:
            line = await asyncio.to_thread(proc.stderr.readline)
            assert line, f"atlascar2 record ended early ({proc.poll()})"
            assert asyncio.get_running_loop().time() < deadline, "no progress from atlascar2 record"
            found = re.search(r"\((\d+) on disk\)", line)
            if found:
                durable.append(int(found.group(1)))
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
        if proc.stderr is not None:
            proc.stderr.close()
        await rig.stop()
    assert proc.returncode == -signal.SIGKILL
    log = DriveLog.open(out)
    assert not log.files[0].complete  # killed: no summary, no footer
    messages = list(log.messages())
    assert len(messages) >= durable[-1] > 0  # everything it had reported on disk reads back
    assert {m.sensor for m in messages if isinstance(m, LidarChunk)} == set(config.enabled_sensors)
    for damage in log.damage:  # at most the chunk being filled is cut
        assert damage.path == out and damage.offset is not None


def test_record_refuses_bad_arguments_with_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from daemon.cli import main

    path = _config_file(tmp_path)
    assert main(["record", "-o", str(tmp_path), "--config", str(path)]) == 2
    assert "is a directory" in capsys.readouterr().err
    assert main(["record", "-o", str(tmp_path / "x.mcap"), "--config", str(path), "--duration", "-1"]) == 2
    assert "--duration must be positive" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("recording: {chunk_interval_s: 0}\n")
    assert main(["record", "-o", str(tmp_path / "x.mcap"), "--config", str(bad)]) == 2
    assert "recording.chunk_interval_s" in capsys.readouterr().err


async def test_a_full_disk_stops_the_daemons_recording_never_the_daemon(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """`run --record`: the disk fills after a few chunks (fsync reports ENOSPC); the recording stops with a
    failed `recorder` component in health, the daemon goes on deciding."""
    from daemon.recording import writer as writer_module
    from daemon.service.daemon import NavDaemon
    from daemon.service.notify import Notifier
    from daemon.service.recording import RecordingTap

    calls = {"n": 0}

    def fsync(fd: int) -> None:
        calls["n"] += 1
        if calls["n"] > 2:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(writer_module, "os", types.SimpleNamespace(fsync=fsync))
    config = load_config(_config_file(tmp_path, fsync=True, chunk_interval_s=0.1))
    clock = SystemClock()
    tap = RecordingTap(config, tmp_path / "run.mcap", clock=clock)
    outputs: list[tuple[int, str, Any]] = []
    rig = EmulatedCar(config, Scenario(faults=()), clock)
    daemon = NavDaemon(config, clock=clock, notifier=Notifier(None), recording=tap,
                       on_output=lambda key, message: outputs.append((clock.monotonic_ns(), key, message)))
    await rig.start()
    task = asyncio.create_task(daemon.run())
    try:
        deadline = asyncio.get_running_loop().time() + 90 * machine_slowdown()
        while not daemon.ready and not task.done():
            assert asyncio.get_running_loop().time() < deadline, "the daemon did not get ready"
            await asyncio.sleep(0.05)
        rig.go(clock.monotonic_ns())
        while tap.status().state is not RecorderState.FAILED:
            assert asyncio.get_running_loop().time() < deadline and not task.done(), tap.status()
            await asyncio.sleep(0.05)
        failed_ns = clock.monotonic_ns()

        def after(key: str) -> list[Any]:
            return [m for at, k, m in outputs if k == key and at > failed_ns]

        while len(after("decision")) <= 10 or not after("health"):  # the daemon goes on deciding and reporting
            assert asyncio.get_running_loop().time() < deadline and not task.done(), "the daemon stopped"
            await asyncio.sleep(0.05)
    finally:
        daemon.request_stop()
        await asyncio.wait_for(task, 10.0)
        await rig.stop()
    status = tap.status()
    assert status.error is not None and status.error.errno == errno.ENOSPC
    health = after("health")
    recorder = health[-1].components["recorder"]
    assert recorder.state == "failed" and "No space left on device" in recorder.reason
    assert health[-1].state in ("ok", "degraded")  # the daemon's own state is its planner's
    log = DriveLog.open(tmp_path / "run.mcap")  # what was durable before the disk filled reads back
    assert sum(1 for _ in log.messages()) > 0
    assert json.loads(log.metadata["atlascar2.recording"]["format_version"]) == 1
