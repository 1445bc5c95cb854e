"""LMS1xx set-up against the emulator: every setting written and read back, refusals, identity, the 30 s
scan-configuration change, inspect."""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Any

import numpy as np
import pytest

from daemon.core.clock import ManualClock
from drivers.sick.errors import SettingRefused
from drivers.sick.link import LinkState, ReceivedScan, StateChange
from drivers.sick.lms import telegrams as T
from drivers.sick.lms.client import LmsClient
from drivers.sick.lms.emulator import LmsEmulator
from drivers.sick.lms.setup import LmsSetup, device_angle
from drivers.sick.lms.synthetic import SyntheticScans

pytestmark = pytest.mark.timeout(90)

WRONG = {  # a device someone else set up
    "scan_config": T.ScanConfig(2500, (T.Sector(2500, -450000, 2250000),)),
    "output_range": T.OutputRange((T.Sector(2500, 0, 1800000),)),
    "data_config": T.SetDataConfig(channel=3, remission=1, time=0, output_interval=2),
    "mean_filter": T.MeanFilter(1, 10, 0),
    "particle_filter": T.ParticleFilter(1, 700),
    "fog_filter": T.FogFilter(1),
}
FIELD = (math.radians(-100.0), math.radians(100.0))


class Record:
    def __init__(self) -> None:
        self.scans: list[ReceivedScan[Any]] = []
        self.states: list[StateChange] = []


@asynccontextmanager
async def running(clock: Any, emulator: LmsEmulator, **options: Any) -> AsyncIterator[tuple[LmsClient, Record]]:
    await emulator.start()
    record = Record()
    options.setdefault("request_timeout_s", 0.5)
    client = LmsClient("127.0.0.1", emulator.port, framing=emulator.framing, on_scan=record.scans.append,
                       on_state=record.states.append, clock=clock, silence_timeout_s=0.5, **options)
    client.start()
    try:
        yield client, record
    finally:
        await client.stop()
        await emulator.stop()


def check(client: LmsClient, name: str) -> Any:
    return next(c for c in client.settings if c.name == name)


@pytest.mark.parametrize("framing", ["cola-b", "cola-a"])
async def test_every_setting_is_written_and_read_back(stepped_clock: Any, framing: str) -> None:
    emulator = LmsEmulator(SyntheticScans(), framing=framing, clock=stepped_clock.clock,  # type: ignore[arg-type]
                           warmup_s=0.05, scancfg_settle_s=0.5, stored=WRONG)
    setup = LmsSetup(scan_frequency_hz=50.0, start_angle_rad=FIELD[0], end_angle_rad=FIELD[1], rssi=True)
    async with running(stepped_clock.clock, emulator, setup=setup) as (client, record):
        await stepped_clock.run_until(lambda: len(record.scans) >= 3, 5.0, "scans")
        assert emulator.scan_config.frequency == 5000 and emulator.scan_config.sectors[0].resolution == 5000
        sector = emulator.output_range.sectors[0]
        assert (sector.start_angle, sector.stop_angle) == (-100000, 1900000) and sector.resolution == 5000
        config = emulator.data_config
        assert (config.channel, config.remission, config.time, config.output_interval) == (1, 1, 1, 1)
        assert not emulator.mean_filter.enabled and not emulator.particle_filter.enabled
        assert emulator.particle_filter.threshold == 700  # switched off, its threshold left as it was
        assert not emulator.fog_filter.fog
        for name in ("LMPoutputRange", "LMDscandatacfg", "LFPmeanfilter", "LFPparticle", "MSsuppmode"):
            writes = [i for i, r in enumerate(emulator.requests) if r == ("sWN", name)]
            reads = [i for i, r in enumerate(emulator.requests) if r == ("sRN", name)]
            assert writes and reads[0] < writes[0] < reads[1], name  # read, written, read back
        statuses = {c.name: c.status for c in client.settings}
        assert statuses == dict.fromkeys(("scan configuration", "output range", "scan data", "mean filter",
                                          "particle filter", "fog filter"), "changed")
        assert check(client, "mean filter").device == "10 scans" and check(client, "mean filter").now == "off"
        assert check(client, "output range").now == "-100 .. +100 deg"
        scan = record.scans[-1].scan
        assert scan.rssi is not None  # the RSSI channel is on
        assert math.degrees(scan.angles[0]) == pytest.approx(-100.0) and math.degrees(scan.angles[-1]) == \
            pytest.approx(100.0)  # only the output range is sent


async def test_a_write_the_device_does_not_keep_is_a_mismatch_with_a_bounded_retry_rate() -> None:
    clock = ManualClock(start_ns=10**9)
    emulator = LmsEmulator(SyntheticScans(), clock=clock, stored={"mean_filter": T.MeanFilter(1, 10, 0)})
    emulator.ignore_writes.add("LFPmeanfilter")
    await emulator.start()
    states: list[StateChange] = []
    client = LmsClient("127.0.0.1", emulator.port, clock=clock, on_state=states.append)
    client.start()
    waits = []
    try:
        for n in range(1, 5):
            await _wait(lambda n=n: sum("next attempt in" in s.reason for s in states) >= n, f"refusal {n}")
            assert client.next_attempt_ns is not None
            waits.append((client.next_attempt_ns - clock.monotonic_ns()) / 1e9)
            clock.set(client.next_attempt_ns)
    finally:
        await client.stop()
        await emulator.stop()
    assert waits == [5.0, 10.0, 20.0, 40.0]
    logins = sum(r == ("sMN", "SetAccessMode") for r in emulator.requests)
    assert logins == 4  # one connection per attempt: no tight reconnect loop
    reason = next(s.reason for s in states if s.state is LinkState.ERROR)
    assert reason.startswith("mean filter (LFPmeanfilter): cannot set off: accepted, but the device reads back "
                             "10 scans")


async def _wait(predicate: Callable[[], bool], what: str) -> None:
    for _ in range(3000):
        if predicate():
            return
        await asyncio.sleep(0.002)
    pytest.fail(f"{what}: not reached", pytrace=False)


async def test_a_refused_write_names_the_variable_value_and_sfa(stepped_clock: Any) -> None:
    emulator = LmsEmulator(SyntheticScans(), clock=stepped_clock.clock, stored={"fog_filter": T.FogFilter(1)})
    emulator.fail_requests["sWN MSsuppmode"] = 10
    async with running(stepped_clock.clock, emulator) as (client, record):
        await stepped_clock.run_until(lambda: client.refusal is not None, 5.0, "the refusal")
        assert isinstance(client.refusal, SettingRefused)
        message = str(client.refusal)
        assert message.startswith("fog filter (MSsuppmode): cannot set off: the device refused")
        assert "sFA A, variable write access denied" in message and message.endswith("it has on")
        assert not record.scans and check(client, "fog filter").status == "refused"
        assert client.health().refusal == message


async def test_filters_and_identity_reads_the_device_lacks_are_harmless(stepped_clock: Any) -> None:
    emulator = LmsEmulator(SyntheticScans(), clock=stepped_clock.clock)
    for name in ("LFPmeanfilter", "LFPparticle", "MSsuppmode", "DeviceIdent", "SerialNumber", "ODpwrc"):
        emulator.fail_requests[name] = 3  # unknown variable index
    async with running(stepped_clock.clock, emulator) as (client, record):
        await stepped_clock.run_until(lambda: len(record.scans) >= 2, 5.0, "scans")
        for name in ("mean filter", "particle filter", "fog filter"):
            assert check(client, name).status == "unsupported"
            assert "sFA 3, unknown variable index" in check(client, name).answer
        identity = client.identity
        assert identity is not None and identity.unavailable == ("DeviceIdent", "SerialNumber", "ODpwrc")
        assert identity.firmware == "V1.80.2" and identity.model is None and identity.power_on_count is None


async def test_a_filter_wanted_on_that_the_device_lacks_is_refused(stepped_clock: Any) -> None:
    emulator = LmsEmulator(SyntheticScans(), clock=stepped_clock.clock)
    emulator.fail_requests["LFPparticle"] = 3
    async with running(stepped_clock.clock, emulator, setup=LmsSetup(particle_filter=True)) as (client, _):
        await stepped_clock.run_until(lambda: client.refusal is not None, 5.0, "the refusal")
        assert "particle filter (LFPparticle): cannot set on: the device cannot read it" in str(client.refusal)


async def test_filters_are_switched_on_when_configured(stepped_clock: Any) -> None:
    emulator = LmsEmulator(SyntheticScans(), clock=stepped_clock.clock)
    setup = LmsSetup(mean_filter_scans=5, particle_filter=True, fog_filter=True)
    async with running(stepped_clock.clock, emulator, setup=setup) as (_client, record):
        await stepped_clock.run_until(lambda: len(record.scans) >= 1, 5.0, "scans")
    assert emulator.mean_filter == T.MeanFilter(1, 5, 0)
    assert emulator.particle_filter == T.ParticleFilter(1, 500) and emulator.fog_filter == T.FogFilter(1)


@pytest.mark.parametrize(("ready_timeout_s", "streams"), [(45.0, True), (20.0, False)])
async def test_the_ready_wait_allows_for_a_30_s_scan_configuration_change(stepped_clock: Any, ready_timeout_s: float,
                                                                          streams: bool) -> None:
    stepped_clock.step_s = 0.05  # 30 s of clock time in coarser steps
    emulator = LmsEmulator(SyntheticScans(), clock=stepped_clock.clock, scancfg_settle_s=30.0,
                           stored={"scan_config": T.ScanConfig(2500, (T.Sector(2500, -450000, 2250000),))})
    setup = LmsSetup(scan_frequency_hz=50.0)
    async with running(stepped_clock.clock, emulator, setup=setup, ready_timeout_s=ready_timeout_s) \
            as (client, record):
        start = stepped_clock.now_s
        if streams:
            took = await stepped_clock.run_until(lambda: bool(record.scans), 40.0, "scans after the change")
            assert 30.0 <= took < 31.0
            assert not any(s.state is LinkState.ERROR for s in record.states)
            assert dict(client.identity.details)["measurement_state"] == "ready for measurement"  # type: ignore[union-attr]
        else:
            await stepped_clock.run_until(lambda: any(s.state is LinkState.ERROR for s in record.states), 25.0,
                                          "the ready timeout")
            error = next(s for s in record.states if s.state is LinkState.ERROR)
            assert error.reason == "device not ready after 20 s: STlms status 2 (configuration)"
            assert stepped_clock.now_s - start >= 20.0


async def test_save_to_device_keeps_the_settings_over_a_power_cycle(stepped_clock: Any) -> None:
    for save in (False, True):
        emulator = LmsEmulator(SyntheticScans(), clock=stepped_clock.clock, stored={"fog_filter": T.FogFilter(1)})
        async with running(stepped_clock.clock, emulator, setup=LmsSetup(save_to_device=save)) as (client, record):
            await stepped_clock.run_until(lambda: len(record.scans) >= 1, 5.0, "scans")
            assert (("sMN", "mEEwriteall") in emulator.requests) is save
            if save:
                assert check(client, "saved settings").status == "changed"
        emulator.power_cycle()
        assert emulator.fog_filter.fog == (0 if save else 1)


async def test_inspect_reads_without_logging_in_or_changing_anything_until_asked(stepped_clock: Any) -> None:
    emulator = LmsEmulator(SyntheticScans(), clock=stepped_clock.clock, stored=WRONG)
    await emulator.start()
    try:
        setup = LmsSetup(scan_frequency_hz=50.0, rssi=True)
        client = LmsClient("127.0.0.1", emulator.port, clock=stepped_clock.clock, setup=setup)
        report = await client.inspect()
        assert report.error is None and not report.applied
        assert all(command == "sRN" for command, _ in emulator.requests)  # no log-in, no write, no start
        assert {c.name for c in report.changes} == {"scan configuration", "output range", "scan data", "mean filter",
                                                    "particle filter", "fog filter"}
        assert check(client, "output range").device == "-90 .. +90 deg"
        identity = report.identity
        assert identity is not None and identity.model == "LMS1xx emulator" and identity.serial == "18090362"
        assert identity.operating_hours == pytest.approx(111.0) and identity.power_on_count == 63
        assert identity.state == "ready"
        task = asyncio.ensure_future(client.inspect(apply=True))
        await stepped_clock.run_until(task.done, 5.0, "the applying visit")
        applied = task.result()
        assert applied.error is None and emulator.mean_filter.enabled == 0 and emulator.data_config.remission == 1
        # The new scan configuration reset the output range to the whole field, which is what is configured.
        assert {c.name for c in applied.changes} == {c.name for c in report.changes} - {"output range"}
        assert check(client, "output range").status == "ok"
    finally:
        await emulator.stop()


async def test_a_refused_password_is_a_setting_refusal(stepped_clock: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(T.ACCESS_LEVELS, 3, ("authorized client", 0x12345678))
    emulator = LmsEmulator(SyntheticScans(), clock=stepped_clock.clock)
    async with running(stepped_clock.clock, emulator) as (client, _):
        await stepped_clock.run_until(lambda: client.refusal is not None, 5.0, "the refusal")
        assert str(client.refusal) == ("log in (SetAccessMode): cannot set user level 3 (authorized client): "
                                       "sAN SetAccessMode 0: the password was not accepted")


def test_setup_refuses_what_the_device_cannot_run() -> None:
    with pytest.raises(ValueError, match="25 or 50 Hz"):
        LmsSetup(scan_frequency_hz=35.0)
    with pytest.raises(ValueError, match="start < end"):
        LmsSetup(start_angle_rad=1.0, end_angle_rad=0.5)
    with pytest.raises(ValueError, match="0 \\(off\\) or 2 to 100"):
        LmsSetup(mean_filter_scans=1)
    assert device_angle(math.radians(-135.0)) == -450000 and device_angle(0.0) == 900000
    assert np.isclose(LmsSetup().output_range_values, (-450000, 2250000)).all()
