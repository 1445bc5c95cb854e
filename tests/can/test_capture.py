"""The real i-MiEV capture decodes to the documented values; the same checks on logs the tests make."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import can
import pytest

from daemon.core.clock import NS_PER_S
from drivers.obd2.dbc import load_dbc
from drivers.obd2.emulator import ImievBroadcaster
from drivers.obd2.logs import read_log, write_log
from drivers.obd2.motion import ConstantMotion, MotionSample
from drivers.obd2.replay import LogDecoder
from drivers.obd2.state import Gear, Source

ROOT = Path(__file__).resolve().parents[2]
DB = load_dbc()
CAPTURE = "can/imiev_parked_candump.log"


def replay(messages) -> LogDecoder:  # type: ignore[no-untyped-def]
    decoder = LogDecoder(DB)
    for msg in messages:
        decoder.feed(msg)
    return decoder


def check_periods(decoder: LogDecoder) -> None:
    for frame_id, period_ms in ((0x236, 10.0), (0x215, 20.0), (0x412, 100.0)):
        median = decoder.periods.summary(frame_id).median_ms
        assert median == pytest.approx(period_ms, rel=0.02), f"0x{frame_id:03X}: {median} ms"


@pytest.mark.shared_data
def test_the_real_capture_decodes_to_the_documented_values(shared_data: Callable[[str], Path]) -> None:
    decoder = replay(read_log(shared_data(CAPTURE)))
    state = decoder.snapshot()
    assert decoder.frames == 54212 and len(decoder.periods.ids()) == 52
    assert math.degrees(state.steering_wheel_angle.value) == pytest.approx(8.5)  # type: ignore[arg-type]
    assert state.steering_wheel_angle.source is Source.BROADCAST
    assert (state.speed.value, state.speed.source) == (0.0, Source.BROADCAST)
    assert state.gear.value is Gear.P
    assert state.raw.odometer_km == 95059
    check_periods(decoder)
    health = decoder.decoder.health
    assert (health.crc_errors, health.counter_repeated, health.counter_skipped) == (0, 0, 0)
    assert health.frames[0x236] == 3336 and not health.length_errors and decoder.listener.bad_frames == 0


def made_up_log(seconds: float, motion: MotionSample, jitter_ns: int = 0) -> list[can.Message]:
    """The emulator's broadcast at its real periods plus an unrelated id, as a recorded bus would hold it."""
    broadcaster = ImievBroadcaster(DB, ConstantMotion(motion), odometer_km=12345.0)
    frames = []
    for step, t_ns in enumerate(range(0, int(seconds * NS_PER_S), 1_000_000)):
        for msg in broadcaster.due(t_ns):
            offset_ns = step * 7919 % (2 * jitter_ns + 1) - jitter_ns if jitter_ns else 0
            msg.timestamp = 1_700_000_000 + (t_ns + offset_ns) / NS_PER_S
            frames.append(msg)
        if step % 5 == 0:
            frames.append(can.Message(arbitration_id=0x6E1, data=bytes(8), is_extended_id=False,
                                      timestamp=1_700_000_000 + t_ns / NS_PER_S))
    frames.sort(key=lambda m: m.timestamp)
    return frames


def test_a_made_up_log_decodes_the_same_way() -> None:
    decoder = replay(made_up_log(3.0, MotionSample(50 / 3.6, math.radians(-120.0), Gear.D), jitter_ns=300_000))
    state = decoder.snapshot()
    assert state.speed.value == pytest.approx(50 / 3.6)
    assert math.degrees(state.steering_wheel_angle.value) == pytest.approx(-120.0)  # type: ignore[arg-type]
    assert state.gear.value is Gear.D and state.raw.odometer_km == 12345
    check_periods(decoder)
    assert decoder.decoder.health.total_errors == 0


def test_a_made_up_log_with_dropped_and_corrupted_frames_reports_them() -> None:
    frames = [m for m in made_up_log(1.0, MotionSample(1.0, 0.1, Gear.R))]
    steering = [i for i, m in enumerate(frames) if m.arbitration_id == 0x236]
    frames[steering[20]].data[7] ^= 0xFF  # one bad CRC
    del frames[steering[10]]  # one lost frame: a skipped counter
    decoder = replay(frames)
    health = decoder.decoder.health
    # the frame dropped for its CRC is missing from the counter sequence too: two skips
    assert (health.counter_skipped, health.counters_skipped_total, health.crc_errors) == (2, 2, 1)
    assert decoder.listener.bad_frames == 1 and "CRC" in (decoder.listener.last_error or "")


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "daemon.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)


def test_can_dump_json_on_a_made_up_log(tmp_path: Path) -> None:
    path = tmp_path / "made_up.blf"
    write_log(path, made_up_log(2.0, MotionSample(10.0, math.radians(45.0), Gear.D)))
    result = run_cli("can-dump", "--log", str(path), "--json", "--every", "0.5")
    assert result.returncode == 0, result.stderr
    lines = [json.loads(line) for line in result.stdout.splitlines()]
    states, summary = lines[:-1], lines[-1]["summary"]
    assert [s["t_s"] for s in states] == [0.5, 1.0, 1.5]
    assert all(s["speed_mps"] == pytest.approx(10.0, abs=0.01) and s["speed_source"] == "broadcast" for s in states)
    assert all(s["steering_wheel_angle_deg"] == 45.0 and s["gear"] == "D" for s in states)
    assert states[0]["road_wheel_angle_deg"] == pytest.approx(45.0 / 15.0)  # the default steering ratio
    assert states[0]["counter_errors"] == {"crc": 0, "repeated": 0, "skipped": 0, "length": 0}
    assert summary["ids"]["0x236"]["median_period_ms"] == pytest.approx(10.0, rel=0.02)
    assert summary["ids"]["0x236"]["dbc_period_ms"] == 10 and summary["odometer_km"] == 12345


@pytest.mark.shared_data
def test_can_dump_json_on_the_real_capture(shared_data: Callable[[str], Path]) -> None:
    result = run_cli("can-dump", "--log", str(shared_data(CAPTURE)), "--json", "--every", "1.0")
    assert result.returncode == 0, result.stderr
    lines = [json.loads(line) for line in result.stdout.splitlines()]
    assert len(lines) == 34  # 33 states (one per second of 33.4 s) and the summary
    assert {(s["steering_wheel_angle_deg"], s["speed_mps"], s["gear"]) for s in lines[:-1]} == {(8.5, 0.0, "P")}
    summary = lines[-1]["summary"]
    assert summary["broadcast"]["crc_errors"] == 0 and summary["broadcast"]["counter_skipped"] == 0
    assert summary["ids"]["0x412"]["median_period_ms"] == pytest.approx(100.0, rel=0.01)


def test_can_dump_on_a_missing_or_broken_log_says_why(tmp_path: Path) -> None:
    result = run_cli("can-dump", "--log", str(tmp_path / "nope.log"), "--json")
    assert result.returncode == 1 and "no such CAN log" in result.stderr
    broken = tmp_path / "broken.log"
    broken.write_text("(1660146828.100594) slcan0 236#101110004000006F\nthis is not candump\n")
    result = run_cli("can-dump", "--log", str(broken), "--json")
    assert "unreadable after 1 frames" in result.stderr or result.returncode == 0
    summary = json.loads(result.stdout.splitlines()[-1])["summary"]
    assert summary["frames"] >= 1


def test_can_dump_lists_the_standard_pids() -> None:
    result = run_cli("can-dump", "--list-pids")
    assert result.returncode == 0 and "vehicle_speed" in result.stdout and "0x0D" in result.stdout
