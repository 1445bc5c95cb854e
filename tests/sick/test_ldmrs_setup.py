"""LD-MRS set-up against the emulator: every setting written and read back, refusals, geometry, inspect."""

from __future__ import annotations

import math
import re
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

import numpy as np
import pytest

from daemon.core.clock import ManualClock, seconds_to_ns
from drivers.sick.errors import SettingRefused
from drivers.sick.ldmrs import codec as L
from drivers.sick.ldmrs.client import LdmrsClient, firmware_text
from drivers.sick.ldmrs.emulator import LdmrsEmulator
from drivers.sick.ldmrs.setup import LdmrsSetup, even_ticks
from drivers.sick.ldmrs.synthetic import SyntheticScans
from drivers.sick.link import LinkState, ReceivedScan, StateChange

pytestmark = pytest.mark.timeout(60)

WRONG = {  # a device someone else set up: every setting the planner relies on is off what it needs
    L.PARAM_ANGULAR_RESOLUTION: L.RESOLUTION_FOCUSED, L.PARAM_SCAN_FREQUENCY: 3200,
    L.PARAM_START_ANGLE: 1200, L.PARAM_END_ANGLE: L.int16_parameter(-1000), L.PARAM_RANGE_REDUCTION: 1,
    L.PARAM_IGNORE_NEAR_RANGE: 1, L.PARAM_SENSITIVITY_CONTROL: 1, L.PARAM_MOUNTING_X: 120,
    L.PARAM_MOUNTING_Y: L.int16_parameter(-40), L.PARAM_MOUNTING_Z: 35, L.PARAM_MOUNTING_YAW: 320,
    L.PARAM_MOUNTING_PITCH: 16, L.PARAM_MOUNTING_ROLL: L.int16_parameter(-8),
    L.PARAM_DATA_OUTPUT_FLAGS: L.data_output_flags(scans=True, objects=True, errors=False),
}


class Record:
    def __init__(self) -> None:
        self.scans: list[ReceivedScan[L.LdmrsScan]] = []
        self.states: list[StateChange] = []


@asynccontextmanager
async def running(stepped: Any, emulator: LdmrsEmulator, **options: Any) -> AsyncIterator[tuple[LdmrsClient, Record]]:
    port = await emulator.start()
    record = Record()
    client = LdmrsClient("127.0.0.1", port, on_scan=record.scans.append, on_state=record.states.append,
                         clock=stepped.clock, silence_timeout_s=0.5, **options)
    client.start()
    try:
        yield client, record
    finally:
        await client.stop()
        await emulator.stop()


def check(client: LdmrsClient, name: str) -> Any:
    return next(c for c in client.settings if c.name == name)


async def test_every_setting_is_written_and_read_back(stepped_clock: Any) -> None:
    emulator = LdmrsEmulator(SyntheticScans(), clock=stepped_clock.clock, parameters=WRONG)
    setup = LdmrsSetup(scan_frequency_hz=25.0)
    async with running(stepped_clock, emulator, setup=setup) as (client, record):
        await stepped_clock.run_until(lambda: len(record.scans) >= 3, 5.0, "scans")
        memory = emulator.memory
        assert memory[L.PARAM_ANGULAR_RESOLUTION] == L.RESOLUTION_CONSTANT
        assert memory[L.PARAM_SCAN_FREQUENCY] == 6400 and emulator.period_s == 0.04
        assert memory.field_ticks() == (1600, -1920)
        assert memory[L.PARAM_RANGE_REDUCTION] == 0 and memory[L.PARAM_IGNORE_NEAR_RANGE] == 0
        assert memory[L.PARAM_SENSITIVITY_CONTROL] == 0
        assert [memory[p] for p in L.MOUNTING_PARAMETERS] == [0] * 6
        assert memory[L.PARAM_DATA_OUTPUT_FLAGS] == 0xFFEE
        written = {c.parameter for c in emulator.commands_received if isinstance(c, L.SetParameter)}
        read = {c.parameter for c in emulator.commands_received if isinstance(c, L.GetParameter)}
        assert set(WRONG) <= written and set(WRONG) <= read
        # The constant resolution went in before the faster rate: the device refuses 25 Hz while focused.
        order = [c.parameter for c in emulator.commands_received if isinstance(c, L.SetParameter)]
        assert order.index(L.PARAM_ANGULAR_RESOLUTION) < order.index(L.PARAM_SCAN_FREQUENCY)
        statuses = {c.name: c.status for c in client.settings}
        assert statuses == {"beam tilt": "read", "upside-down mode": "read", "angular resolution": "changed",
                            "scan frequency": "changed", "scan angles": "changed", "range reduction": "changed",
                            "ignore near range": "changed", "sensitivity control": "changed",
                            "stored mounting": "changed", "data output": "changed"}
        near = check(client, "ignore near range")
        assert (near.device, near.now, near.wanted) == ("on", "off", "off")
        mounting = check(client, "stored mounting")
        assert mounting.device.startswith("x 120 cm, y -40 cm") and mounting.now == "zero"


async def test_a_device_with_ignore_near_range_on_shows_near_obstacles_once_switched_off(
        stepped_clock: Any) -> None:
    """With ignore near range on (and the lower layers' range reduced), everything within 15 m is missing."""
    emulator = LdmrsEmulator(SyntheticScans(), clock=stepped_clock.clock,
                             parameters={L.PARAM_IGNORE_NEAR_RANGE: 1, L.PARAM_RANGE_REDUCTION: 1})
    before = L.decode_scan(emulator._apply_settings(SyntheticScans().next_scan(0) or b""))
    assert before.point_count and before.range_m.min() > 15.0  # the box at 4 m and the wall at 12 m are gone
    async with running(stepped_clock, emulator) as (_client, record):
        await stepped_clock.run_until(lambda: len(record.scans) >= 2, 5.0, "scans")
        assert emulator.memory[L.PARAM_IGNORE_NEAR_RANGE] == 0
        near = record.scans[-1].scan
        assert near.valid.any() and near.range_m[near.valid].min() < 5.0  # the box 4 m ahead is back


async def test_a_write_the_device_does_not_keep_is_a_mismatch_with_a_bounded_retry_rate() -> None:
    clock = ManualClock(start_ns=seconds_to_ns(1.0))
    emulator = LdmrsEmulator(SyntheticScans(), clock=clock, parameters={L.PARAM_IGNORE_NEAR_RANGE: 1})
    emulator.memory.ignore_writes.add(L.PARAM_IGNORE_NEAR_RANGE)
    port = await emulator.start()
    states: list[StateChange] = []
    client = LdmrsClient("127.0.0.1", port, clock=clock, on_state=states.append)
    client.start()
    attempts = []
    try:
        for n in range(1, 7):
            await _wait(lambda n=n: sum("next attempt in" in s.reason for s in states) >= n, f"refusal {n}")
            assert client.next_attempt_ns is not None
            attempts.append(round((client.next_attempt_ns - clock.monotonic_ns()) / 1e9, 6))
            health = client.health()
            assert health.state is LinkState.ERROR and health.refusal is not None
            clock.set(client.next_attempt_ns)
    finally:
        await client.stop()
        await emulator.stop()
    assert attempts == [5.0, 10.0, 20.0, 40.0, 60.0, 60.0]  # 6 tries in 135 s of clock time, not 135 s / 50 ms
    reason = next(s.reason for s in states if s.state is LinkState.ERROR)
    assert reason.startswith("ignore near range (0x110A): cannot set off: accepted, but the device reads back on")
    assert check(client, "ignore near range").status == "mismatch"
    assert emulator.memory[L.PARAM_START_ANGLE] == 1600  # unchanged: nothing after the refusal was written


async def _wait(predicate: Any, what: str) -> None:
    import asyncio

    for _ in range(2000):
        if predicate():
            return
        await asyncio.sleep(0.002)
    pytest.fail(f"{what}: not reached", pytrace=False)


async def test_a_refused_write_names_the_parameter_value_and_answer(stepped_clock: Any) -> None:
    emulator = LdmrsEmulator(SyntheticScans(), clock=stepped_clock.clock, parameters={L.PARAM_SENSITIVITY_CONTROL: 1})
    emulator.memory.refuse_writes.add(L.PARAM_SENSITIVITY_CONTROL)
    async with running(stepped_clock, emulator) as (client, record):
        await stepped_clock.run_until(lambda: client.refusal is not None, 5.0, "the refusal")
        assert isinstance(client.refusal, SettingRefused)
        message = str(client.refusal)
        assert message.startswith("sensitivity control (0x110B): cannot set off: the device refused")
        assert "0x8010" in message and message.endswith("it has on")
        assert not record.scans and emulator.measuring  # measurement started again for the device's other clients


async def test_settings_the_device_lacks_are_harmless_when_wanted_off(stepped_clock: Any) -> None:
    emulator = LdmrsEmulator(SyntheticScans(), clock=stepped_clock.clock,
                             unsupported={L.PARAM_RANGE_REDUCTION, L.PARAM_IGNORE_NEAR_RANGE, L.PARAM_UPSIDE_DOWN,
                                          L.PARAM_OPERATING_MINUTES})
    async with running(stepped_clock, emulator) as (client, record):
        await stepped_clock.run_until(lambda: len(record.scans) >= 2, 5.0, "scans")
        assert check(client, "range reduction").status == "unsupported"
        assert check(client, "ignore near range").status == "unsupported"
        assert check(client, "upside-down mode").status == "unsupported" and not client.upside_down
        assert client.identity is not None and client.identity.operating_hours is None
        assert client.identity.unavailable == ("operating minutes (0x3500)",)


async def test_a_setting_wanted_on_that_the_device_lacks_is_refused(stepped_clock: Any) -> None:
    emulator = LdmrsEmulator(SyntheticScans(), clock=stepped_clock.clock, unsupported={L.PARAM_SENSITIVITY_CONTROL})
    async with running(stepped_clock, emulator, setup=LdmrsSetup(sensitivity_control=True)) as (client, _):
        await stepped_clock.run_until(lambda: client.refusal is not None, 5.0, "the refusal")
        assert "sensitivity control (0x110B): cannot set on: the device cannot read it" in str(client.refusal)


@pytest.mark.parametrize("upside_down", [False, True])
async def test_elevations_follow_the_device_beam_tilt_per_mirror_side(stepped_clock: Any, upside_down: bool) -> None:
    tilt = math.radians(1.2)
    emulator = LdmrsEmulator(SyntheticScans(), clock=stepped_clock.clock, beam_tilt_rad=tilt,
                             parameters={L.PARAM_UPSIDE_DOWN: int(upside_down)})
    async with running(stepped_clock, emulator) as (client, record):
        await stepped_clock.run_until(lambda: len(record.scans) >= 4, 5.0, "scans")
        assert client.beam_tilt_rad == pytest.approx(tilt, abs=1e-4) and client.upside_down is upside_down
        front = next(r.scan for r in record.scans if not r.scan.mirror_rear)
        rear = next(r.scan for r in record.scans if r.scan.mirror_rear)
    for scan in (front, rear):
        ahead = (np.abs(scan.angle_rad) < 1e-9) & scan.valid  # at h = 0 the tilt shifts by exactly +-tilt
        raised = scan.mirror_rear != upside_down
        want = (scan.layer[ahead] - 1.5) * math.radians(0.8) + (tilt if raised else -tilt)
        got = np.arcsin(scan.z[ahead] / scan.range_m[ahead])
        assert ahead.any() and np.allclose(got, want, atol=2e-4)  # the tilt travels in 1e-4 rad steps
        assert np.allclose(scan.elevation_rad[scan.valid], np.arcsin(scan.z / scan.range_m)[scan.valid], atol=1e-9)


async def test_flexres_sectors_are_written_outside_flexres_mode_then_flexres_set(stepped_clock: Any) -> None:
    stored = {L.PARAM_ANGULAR_RESOLUTION: L.RESOLUTION_FLEXRES, L.PARAM_FLEXRES_SECTORS: 2,
              L.PARAM_FLEXRES_START_ANGLE: 1600, L.PARAM_FLEXRES_START_ANGLE + 1: 0, L.PARAM_FLEXRES_RESOLUTION: 32,
              L.PARAM_FLEXRES_RESOLUTION + 1: 32}
    emulator = LdmrsEmulator(SyntheticScans(), clock=stepped_clock.clock, parameters=stored)
    sectors = ((math.radians(50.0), math.radians(0.5)), (math.radians(10.0), math.radians(0.25)),
               (math.radians(-10.0), math.radians(0.5)))
    setup = LdmrsSetup(resolution="flexres", flexres_sectors=sectors)
    async with running(stepped_clock, emulator, setup=setup, flexres_settle_s=2.0) as (client, record):
        started = stepped_clock.now_s
        await stepped_clock.run_until(lambda: len(record.scans) >= 1, 8.0, "scans")
        assert stepped_clock.now_s - started >= 2.0  # it let the device apply the constant resolution first
    memory = emulator.memory
    assert memory[L.PARAM_ANGULAR_RESOLUTION] == L.RESOLUTION_FLEXRES and memory[L.PARAM_FLEXRES_SECTORS] == 3
    assert [L.int16_value(memory[L.PARAM_FLEXRES_START_ANGLE + n]) for n in range(3)] == [1600, 320, -320]
    assert [memory[L.PARAM_FLEXRES_RESOLUTION + n] for n in range(3)] == [16, 8, 16]
    writes = [(c.parameter, c.value) for c in emulator.commands_received if isinstance(c, L.SetParameter)]
    assert writes[0] == (L.PARAM_ANGULAR_RESOLUTION, L.RESOLUTION_CONSTANT)
    assert writes[-1] == (L.PARAM_ANGULAR_RESOLUTION, L.RESOLUTION_FLEXRES)
    assert check(client, "FlexRes sectors").now == "+50 deg at 0.5 deg, +10 deg at 0.25 deg, -10 deg at 0.5 deg"


async def test_a_focused_resolution_from_25_hz_lowers_the_rate_first(stepped_clock: Any) -> None:
    emulator = LdmrsEmulator(SyntheticScans(), clock=stepped_clock.clock, parameters={L.PARAM_SCAN_FREQUENCY: 6400})
    async with running(stepped_clock, emulator, setup=LdmrsSetup(resolution="focused")) as (_client, record):
        await stepped_clock.run_until(lambda: len(record.scans) >= 1, 5.0, "scans")
    assert emulator.memory[L.PARAM_SCAN_FREQUENCY] == 3200  # no rate configured: 12.5 Hz, which focused needs
    assert emulator.memory[L.PARAM_ANGULAR_RESOLUTION] == L.RESOLUTION_FOCUSED


@pytest.mark.parametrize(("stored", "wanted"), [((1600, 1000), (-100, -1000)), ((-200, -1000), (1600, 400))])
async def test_scan_angles_are_written_in_an_order_the_device_accepts(stepped_clock: Any, stored: tuple[int, int],
                                                                      wanted: tuple[int, int]) -> None:
    emulator = LdmrsEmulator(SyntheticScans(), clock=stepped_clock.clock,
                             parameters={L.PARAM_START_ANGLE: L.int16_parameter(stored[0]),
                                         L.PARAM_END_ANGLE: L.int16_parameter(stored[1])})
    setup = LdmrsSetup(start_angle_rad=math.radians(wanted[0] / 32), end_angle_rad=math.radians(wanted[1] / 32))
    async with running(stepped_clock, emulator, setup=setup) as (_client, record):
        await stepped_clock.run_until(lambda: len(record.scans) >= 1, 5.0, "scans")
        assert emulator.memory.field_ticks() == wanted  # each write kept start above end, or it was refused
        ticks = record.scans[-1].scan.angle_ticks
        assert ticks.max() <= wanted[0] and ticks.min() >= wanted[1]  # the device scans that field only


async def test_device_time_is_set_only_when_configured(stepped_clock: Any) -> None:
    for set_time in (False, True):
        emulator = LdmrsEmulator(SyntheticScans(), clock=stepped_clock.clock, power_on_s=100.0)
        async with running(stepped_clock, emulator, setup=LdmrsSetup(set_device_time=set_time)) as (client, record):
            await stepped_clock.run_until(lambda: len(record.scans) >= 1, 5.0, "scans")
            ntp = [c for c in emulator.commands_received if isinstance(c, (L.SetNtpSeconds, L.SetNtpFraction))]
            if not set_time:
                assert not ntp and emulator.device_time_s() < 1000
            else:
                assert len(ntp) == 2 and check(client, "device clock").status == "changed"
                unix = stepped_clock.clock.wall_ns() / 1e9
                assert emulator.device_time_s() - 2_208_988_800 == pytest.approx(unix, abs=0.01)


async def test_save_to_device_keeps_the_settings_over_a_power_cycle(stepped_clock: Any) -> None:
    for save in (False, True):
        emulator = LdmrsEmulator(SyntheticScans(), clock=stepped_clock.clock, parameters={L.PARAM_IGNORE_NEAR_RANGE: 1})
        async with running(stepped_clock, emulator, setup=LdmrsSetup(save_to_device=save)) as (_client, record):
            await stepped_clock.run_until(lambda: len(record.scans) >= 1, 5.0, "scans")
            assert any(isinstance(c, L.SaveConfig) for c in emulator.commands_received) is save
        emulator.power_cycle()
        assert emulator.memory[L.PARAM_IGNORE_NEAR_RANGE] == (0 if save else 1)


async def test_stored_state_survives_a_reconnect(stepped_clock: Any) -> None:
    emulator = LdmrsEmulator(SyntheticScans(), clock=stepped_clock.clock)
    port = await emulator.start()
    try:
        session = emulator.new_session()
        session.receive(L.encode_message(L.SetParameter(L.PARAM_IGNORE_NEAR_RANGE, 1)))
        emulator.drop_connections()
        client = LdmrsClient("127.0.0.1", port, clock=stepped_clock.clock)
        report = await client.inspect()
        assert check(client, "ignore near range").device == "on" and report.error is None
    finally:
        await emulator.stop()


async def test_inspect_reads_without_changing_anything_until_asked(stepped_clock: Any) -> None:
    emulator = LdmrsEmulator(SyntheticScans(), clock=stepped_clock.clock, parameters=WRONG, beam_tilt_rad=0.02)
    port = await emulator.start()
    try:
        client = LdmrsClient("127.0.0.1", port, clock=stepped_clock.clock, setup=LdmrsSetup(scan_frequency_hz=12.5))
        report = await client.inspect()
        assert report.error is None and not report.applied
        assert not any(isinstance(c, (L.SetParameter, L.StopMeasure, L.StartMeasure))
                       for c in emulator.commands_received)
        assert emulator.measuring and emulator.memory[L.PARAM_IGNORE_NEAR_RANGE] == 1
        assert {c.name for c in report.changes} == {"angular resolution", "scan angles", "range reduction",
                                                    "ignore near range", "sensitivity control", "stored mounting",
                                                    "data output"}
        assert check(client, "scan frequency").status == "ok"
        assert report.identity is not None and report.identity.firmware == firmware_text(0x2810) == "2.81.0"
        assert report.identity.operating_hours == pytest.approx(123_456 / 60, abs=0.02)
        applied = await client.inspect(apply=True)
        assert applied.error is None and applied.applied and emulator.memory[L.PARAM_IGNORE_NEAR_RANGE] == 0
        assert {c.name for c in applied.changes} == {c.name for c in report.changes}
        assert emulator.measuring
    finally:
        await emulator.stop()


async def test_inspect_reports_an_unreachable_device() -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    report = await LdmrsClient("127.0.0.1", port).inspect()
    assert report.error is not None and "connection refused" in report.error and report.identity is None


async def test_health_carries_identity_and_settings(stepped_clock: Any) -> None:
    emulator = LdmrsEmulator(SyntheticScans(), clock=stepped_clock.clock)
    async with running(stepped_clock, emulator) as (client, record):
        await stepped_clock.run_until(lambda: len(record.scans) >= 1, 5.0, "scans")
        health = client.health()
        assert health.state is LinkState.STREAMING and health.refusal is None
        assert health.identity is not None and health.identity.family == "LD-MRS"
        assert health.identity.serial == "0911-42" and health.identity.temperature_c is not None
        as_dict = health.to_dict()
        assert as_dict["state"] == "streaming" and as_dict["identity"]["firmware"] == "2.81.0"
        assert {s["name"] for s in as_dict["settings"]} >= {"ignore near range", "beam tilt", "data output"}


def test_setup_refuses_what_the_device_cannot_run() -> None:
    with pytest.raises(ValueError, match=re.escape("focused resolution runs at 12.5 Hz only, not at 25 Hz")):
        LdmrsSetup(scan_frequency_hz=25.0, resolution="focused")
    with pytest.raises(ValueError, match="must be above the end angle"):
        LdmrsSetup(start_angle_rad=math.radians(-10.0), end_angle_rad=math.radians(10.0))
    with pytest.raises(ValueError, match="440"):
        LdmrsSetup(resolution="flexres", flexres_sectors=((math.radians(50.0), math.radians(0.125)),))
    assert even_ticks(math.radians(-59.99)) == -1920 and even_ticks(math.radians(0.03)) == 0
    assert LdmrsSetup().frequency_value is None and LdmrsSetup(resolution="focused").frequency_value == 3200
