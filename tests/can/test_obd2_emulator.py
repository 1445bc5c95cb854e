"""The ECU emulator's sans-IO parts: broadcast periods, counters and CRC, motion sources, OBD-II answers."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import can
import pytest
from cantools.database.can import Database

from daemon.core.config.schema import Freshness, Vehicle
from drivers.obd2 import codec
from drivers.obd2.broadcast import BroadcastDecoder
from drivers.obd2.emulator import EcuConfig, ImievBroadcaster, ObdResponder
from drivers.obd2.emulator.__main__ import build_parser
from drivers.obd2.motion import ConstantMotion, MotionSample, MotionSource, ScriptedMotion, ScriptError, SimulatedMotion
from drivers.obd2.replay import PeriodStats
from drivers.obd2.state import Gear, VehicleStateTracker

MS = 1_000_000


def test_broadcast_runs_at_the_dbc_periods_with_clean_counters_and_crcs(dbc: Database,
                                                                        motion: Callable[..., MotionSource]) -> None:
    motion = ScriptedMotion([(0.0, MotionSample(0.0, 0.0, Gear.P)), (1.0, MotionSample(0.0, 0.0, Gear.D)),
                             (3.0, MotionSample(20.0, math.radians(-200.0), Gear.D))])
    broadcaster = ImievBroadcaster(dbc, motion, odometer_km=100.0)
    decoder = BroadcastDecoder(dbc)
    tracker = VehicleStateTracker(Vehicle(), Freshness())
    periods = PeriodStats()
    for t_ns in range(0, 3000 * MS, MS):
        for msg in broadcaster.due(t_ns):
            periods.add(msg.arbitration_id, t_ns / 1e9)
            tracker.on_broadcast(decoder.feed_message(msg, t_ns))  # type: ignore[arg-type]
    assert decoder.health.total_errors == 0 and decoder.health.frames[0x236] == 300
    for message in dbc.messages:
        assert periods.summary(message.frame_id).median_ms == pytest.approx(message.cycle_time)
    state = tracker.snapshot(3000 * MS)
    assert state.speed.value == pytest.approx(20.0, abs=0.3)  # the last 0x215 frame went out up to 20 ms early
    assert math.degrees(state.steering_wheel_angle.value) == pytest.approx(-200.0, abs=0.6)  # type: ignore[arg-type]
    assert state.gear.value is Gear.D
    assert state.raw.odometer_km == 100  # 20 m in all
    assert state.raw.steering_wheel_rate_deg_s == pytest.approx(-100.0, abs=0.5)


def test_scripted_motion_interpolates_and_holds(motion: Callable[..., MotionSource]) -> None:
    motion = ScriptedMotion([(1.0, MotionSample(2.0, 0.0, Gear.D)), (3.0, MotionSample(6.0, 1.0, Gear.R))])
    assert motion.sample(0.0).speed_mps == 2.0
    middle = motion.sample(2.0)
    assert (middle.speed_mps, middle.steering_wheel_rad, middle.gear) == (4.0, 0.5, Gear.D)
    assert middle.steering_wheel_rate_rad_s == pytest.approx(0.5)
    assert motion.sample(9.0).gear is Gear.R and motion.sample(9.0).steering_wheel_rate_rad_s == 0.0
    with pytest.raises(ScriptError):
        ScriptedMotion([(1.0, MotionSample()), (1.0, MotionSample())])


def test_a_motion_script_file(tmp_path: Path) -> None:
    path = tmp_path / "drive.yaml"
    path.write_text("- {t_s: 0, gear: D}\n- {t_s: 10, speed_mps: 5, steering_wheel_deg: 90, gear: D}\n")
    sample = ScriptedMotion.from_file(path).sample(5.0)
    assert sample.speed_mps == 2.5 and sample.steering_wheel_rad == pytest.approx(math.radians(45))
    (tmp_path / "bad.json").write_text('[{"speed_mps": 1}]')
    with pytest.raises(ScriptError, match="not a motion script"):
        ScriptedMotion.from_file(tmp_path / "bad.json")


def test_simulated_motion_drives_and_stops(motion: Callable[..., MotionSource]) -> None:
    motion = SimulatedMotion()
    assert motion.sample(0.0).speed_mps == 0.0
    assert motion.sample(15.0).speed_mps == pytest.approx(8.0) and motion.sample(15.0).gear is Gear.D
    peak = max(abs(motion.sample(t / 10).steering_wheel_rad) for t in range(400))
    assert peak == pytest.approx(math.pi / 2, rel=0.01)
    assert motion.sample(39.0).speed_mps == 0.0 and motion.sample(39.0).gear is Gear.P


def request(arbitration_id: int, *pids: int, service: int = 0x01) -> can.Message:
    return codec.encode_request(codec.ObdRequest(service, pids, arbitration_id)) if service == 0x01 else \
        can.Message(arbitration_id=arbitration_id, is_extended_id=False,
                    data=bytes([1 + len(pids), service, *pids]).ljust(8, b"\0"))


def answers(out: list[tuple[int, can.Message]]) -> list[tuple[int, bytes]]:
    return [(m.arbitration_id, bytes(m.data)) for _, m in out]


SAMPLE = MotionSample(50 / 3.6, 0.0, Gear.D)


def test_functional_and_physical_requests() -> None:
    responder = ObdResponder([EcuConfig(), EcuConfig(response_id=0x7EA, pids={0x05: b"\x5a"})])
    assert answers(responder.on_frame(request(0x7DF, 0x0D), 0, SAMPLE)) == [(0x7E8, bytes.fromhex("03410D3200000000"))]
    assert answers(responder.on_frame(request(0x7E2, 0x0D), 0, SAMPLE)) == [(0x7EA, bytes.fromhex("037F013100000000"))]
    bitmaps = answers(responder.on_frame(request(0x7DF, 0x00), 0, SAMPLE))
    assert bitmaps == [(0x7E8, bytes.fromhex("0641000008000000")), (0x7EA, bytes.fromhex("0641000800000000"))]
    assert answers(responder.on_frame(request(0x7DF, 0x0D, service=0x09), 0, SAMPLE)) == [
        (0x7E8, bytes.fromhex("037F091100000000")), (0x7EA, bytes.fromhex("037F091100000000"))]
    short = can.Message(arbitration_id=0x7DF, data=b"\x09\x01", is_extended_id=False)
    assert responder.on_frame(short, 0, SAMPLE) == []
    assert responder.malformed == 1


def test_delays_pending_and_silence() -> None:
    responder = ObdResponder([EcuConfig(delay_s=0.02, pending=2, pending_interval_s=0.5),
                              EcuConfig(response_id=0x7E9, silent=True)])
    out = responder.on_frame(request(0x7DF, 0x0D), 1000 * MS, SAMPLE)
    assert [t for t, _ in out] == [1020 * MS, 1520 * MS, 2020 * MS]
    assert [bytes(m.data)[:4] for _, m in out] == [bytes.fromhex("037F0178")] * 2 + [bytes.fromhex("03410D32")]


def test_a_multi_frame_answer_waits_for_flow_control_and_honours_stmin() -> None:
    ecu = EcuConfig(pids={0x0D: b"\x10", 0x05: b"\x5a", 0x0C: b"\x1a\xf8", 0x42: b"\x30\x39"})
    responder = ObdResponder([ecu])
    out = responder.on_frame(request(0x7E0, 0x0D, 0x05, 0x0C, 0x42), 0, SAMPLE)
    assert answers(out) == [(0x7E8, bytes.fromhex("100B410D10055A0C"))]
    flow = can.Message(arbitration_id=0x7E0, data=bytes.fromhex("3000140000000000"), is_extended_id=False)
    rest = responder.on_frame(flow, 10 * MS, SAMPLE)
    assert answers(rest) == [(0x7E8, bytes.fromhex("211AF842303900" + "00"))]
    assert rest[0][0] == 10 * MS + 20 * MS  # STmin 0x14 = 20 ms
    assert responder.on_frame(flow, 50 * MS, SAMPLE) == []  # nothing left to send


def test_a_multi_frame_answer_is_abandoned_without_flow_control() -> None:
    responder = ObdResponder([EcuConfig(pids={0x0D: b"\x10", 0x05: b"\x5a", 0x0C: b"\x1a\xf8", 0x42: b"\x30\x39"})])
    responder.on_frame(request(0x7E0, 0x0D, 0x05, 0x0C, 0x42), 0, SAMPLE)
    late = can.Message(arbitration_id=0x7E0, data=bytes.fromhex("3000000000000000"), is_extended_id=False)
    assert responder.on_frame(late, 2000 * MS, SAMPLE) == []


def test_the_emulator_command_line() -> None:
    args = build_parser().parse_args(["--interface", "socketcan", "--channel", "vcan0", "--negative", "0x0D=0x22",
                                      "--negative", "0x05", "--ecus", "0x7E8", "0x7E9", "--pending", "1"])
    assert args.negative == [(0x0D, 0x22), (0x05, 0x31)] and args.ecus == [0x7E8, 0x7E9] and args.pending == 1
    assert ConstantMotion().sample(1.0) == MotionSample()
