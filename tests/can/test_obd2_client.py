"""The OBD-II client and the driver against the ECU emulator, on python-can's in-process `virtual` bus."""

from __future__ import annotations

import asyncio
import math
import re
import time
from collections.abc import Awaitable, Callable
from contextlib import AbstractContextManager

import can
import pytest
from cantools.database.can import Database

from daemon.core.clock import SystemClock
from daemon.core.config.schema import Can, Freshness, Obd, Vehicle
from drivers.obd2.client import ObdClient, ObdState
from drivers.obd2.driver import CanDriver
from drivers.obd2.emulator import EcuConfig, EcuEmulator, speed_answer
from drivers.obd2.errors import NegativeResponseError, ObdTimeout
from drivers.obd2.guard import GuardedBus, TransmitPolicy
from drivers.obd2.isotp_link import IsoTpLink
from drivers.obd2.motion import MotionSource
from drivers.obd2.state import Gear, Source

pytestmark = pytest.mark.timeout(60)


class ClientOnBus:
    """An ObdClient on a guarded virtual bus with its own notifier, as the driver builds it."""

    def __init__(self, channel: str, **obd: object) -> None:
        settings: dict[str, object] = {"timeout_s": 0.5}
        settings.update(obd)
        self.config = Obd.model_validate(settings)
        self.channel = channel

    async def __aenter__(self) -> ObdClient:
        self.raw = can.Bus(interface="virtual", channel=self.channel)
        self.bus = GuardedBus(self.raw, TransmitPolicy())
        self.notifier = can.Notifier(self.bus, [], timeout=0.05, loop=asyncio.get_running_loop())
        self.client = ObdClient(self.bus, self.notifier, self.config, SystemClock())
        self.client.attach()
        return self.client

    async def __aexit__(self, *exc: object) -> None:
        self.client.close()
        self.notifier.stop()
        self.bus.shutdown()


async def test_probe_reads_the_chained_bitmaps_of_every_ecu(
        emulated_car: Callable[..., AbstractContextManager[EcuEmulator]], new_channel: Callable[[], str]) -> None:
    channel = new_channel()
    ecus = [EcuConfig(pids={0x0D: speed_answer, 0x05: b"\x5a", 0x46: b"\x40", 0xA6: b"\x00\x0e\x81\x40"}),
            EcuConfig(response_id=0x7EA, pids={0x42: b"\x30\x00"})]
    with emulated_car(channel, ecus=ecus, broadcast=False):
        async with ClientOnBus(channel) as client:
            supported = await client.probe()
            links = client.links
    assert supported[0x7E8] >= {0x0D, 0x05, 0x46, 0xA6, 0x20, 0x40, 0x60, 0x80, 0xA0}
    assert supported[0x7EA] >= {0x42, 0x20, 0x40} and 0x0D not in supported[0x7EA]
    assert links == (0x7E8, 0x7EA)  # one ISO-TP stack per answering ECU


async def test_a_chained_bitmap_lost_at_start_up_is_asked_again_while_polling(
        dbc: Database, can_config: Callable[..., Can], driver_bus: Callable[[str], AbstractContextManager[can.BusABC]],
        emulated_car: Callable[..., AbstractContextManager[EcuEmulator]], new_channel: Callable[[], str],
        wait_until: Callable[..., Awaitable[float]]) -> None:
    channel = new_channel()
    ecu = EcuConfig(pids={0x0D: speed_answer, 0x42: b"\x30\x39"}, unanswered={0x20: 3})  # every probe attempt
    with emulated_car(channel, ecus=[ecu]), driver_bus(channel) as bus:
        config = can_config(channel, pids=("vehicle_speed", "control_module_voltage"), timeout_s=0.1)
        async with CanDriver(config, Vehicle(), Freshness(), bus=bus, db=dbc) as driver:
            obd = driver.obd
            assert obd is not None
            await wait_until(lambda: obd.status.polled == ("vehicle_speed",))
            assert obd.unprobed == {(0x7E8, 0x20)}
            await wait_until(lambda: "control_module_voltage" in obd.values)
            status = driver.status().obd
    assert status.polled == ("vehicle_speed", "control_module_voltage") and status.state is ObdState.POLLING
    assert {0x20, 0x40, 0x42} <= status.supported[0x7E8] and obd.unprobed == set()
    assert obd.values["control_module_voltage"][0] == pytest.approx(12.345)


async def test_several_ecus_answer_one_functional_request(
        emulated_car: Callable[..., AbstractContextManager[EcuEmulator]], motion: Callable[..., MotionSource],
        new_channel: Callable[[], str]) -> None:
    channel = new_channel()
    ecus = [EcuConfig(), EcuConfig(response_id=0x7E9, delay_s=0.02)]
    with emulated_car(channel, ecus=ecus, broadcast=False, source=motion(speed_kmh=72.0)):
        async with ClientOnBus(channel) as client:
            reply = await client.request(["vehicle_speed"])
    assert reply.values(0x0D) == {0x7E8: pytest.approx(20.0), 0x7E9: pytest.approx(20.0)}


async def test_a_multi_frame_answer_goes_through_can_isotp_with_guarded_flow_control(
        emulated_car: Callable[..., AbstractContextManager[EcuEmulator]], motion: Callable[..., MotionSource],
        new_channel: Callable[[], str]) -> None:
    channel = new_channel()
    ecu = EcuConfig(pids={0x0D: speed_answer, 0x05: b"\x5a", 0x0C: b"\x1a\xf8", 0x46: b"\x41", 0x42: b"\x30\x39"})
    with emulated_car(channel, ecus=[ecu], broadcast=False, source=motion(speed_kmh=30.0)):
        async with ClientOnBus(channel) as client:
            await client.probe()
            reply = await client.request(["vehicle_speed", "coolant_temperature", "engine_speed",
                                          "ambient_air_temperature", "control_module_voltage"], ecu=0x7E8)
            flow_control = client.bus.sent["flow_control"]  # type: ignore[attr-defined]
    assert reply.values(0x05) == {0x7E8: 50.0} and reply.values(0x42) == {0x7E8: pytest.approx(12.345)}
    assert reply.values(0x0D)[0x7E8] == pytest.approx(30 / 3.6)
    assert flow_control >= 1


async def test_no_answer_is_a_timeout_not_a_crash(emulated_car: Callable[..., AbstractContextManager[EcuEmulator]],
                                                  new_channel: Callable[[], str]) -> None:
    channel = new_channel()
    with emulated_car(channel, ecus=[EcuConfig(silent=True)], broadcast=False):
        async with ClientOnBus(channel, timeout_s=0.1) as client:
            started = time.monotonic()
            with pytest.raises(ObdTimeout, match=re.escape("no answer to service 01 PID 0x0D on 0x7DF within 0.1 s")):
                await client.request(["vehicle_speed"])
            assert time.monotonic() - started >= 0.1
            assert client.status.timeouts == 1 and client.status.requests == 1


async def test_negative_responses_are_reported_with_their_codes(
        emulated_car: Callable[..., AbstractContextManager[EcuEmulator]], new_channel: Callable[[], str]) -> None:
    channel = new_channel()
    ecus = [EcuConfig(negative={0x0D: 0x22}), EcuConfig(response_id=0x7E9, negative={0x0D: 0x31})]
    with emulated_car(channel, ecus=ecus, broadcast=False):
        async with ClientOnBus(channel) as client:
            with pytest.raises(NegativeResponseError, match="conditions not correct") as info:
                await client.request(["vehicle_speed"], expected=[0x7E8, 0x7E9])
    assert info.value.codes == {0x7E8: 0x22, 0x7E9: 0x31}
    assert client.status.negative_responses == 2


async def test_response_pending_waits_beyond_the_timeout(
        emulated_car: Callable[..., AbstractContextManager[EcuEmulator]], motion: Callable[..., MotionSource],
        new_channel: Callable[[], str]) -> None:
    channel = new_channel()
    ecu = EcuConfig(pending=2, pending_interval_s=0.25)
    with emulated_car(channel, ecus=[ecu], broadcast=False, source=motion(speed_kmh=18.0)):
        async with ClientOnBus(channel, timeout_s=0.15, response_pending_timeout_s=2.0) as client:
            reply = await client.request(["vehicle_speed"], ecu=0x7E8)
    assert reply.values(0x0D) == {0x7E8: pytest.approx(5.0)}
    assert client.status.response_pending == 2 and client.status.timeouts == 0


async def test_response_pending_forever_ends_in_a_timeout(
        emulated_car: Callable[..., AbstractContextManager[EcuEmulator]], new_channel: Callable[[], str]) -> None:
    channel = new_channel()
    ecu = EcuConfig(pending=5, pending_interval_s=0.4)
    with emulated_car(channel, ecus=[ecu], broadcast=False):
        async with ClientOnBus(channel, timeout_s=0.1, response_pending_timeout_s=0.2) as client:
            with pytest.raises(ObdTimeout, match="still waiting for 0x7E8"):
                await client.request(["vehicle_speed"], ecu=0x7E8)


async def test_obd_speed_is_the_fallback_when_there_is_no_broadcast(
        dbc: Database, can_config: Callable[..., Can], driver_bus: Callable[[str], AbstractContextManager[can.BusABC]],
        emulated_car: Callable[..., AbstractContextManager[EcuEmulator]], motion: Callable[..., MotionSource],
        new_channel: Callable[[], str], wait_until: Callable[..., Awaitable[float]]) -> None:
    channel = new_channel()
    with emulated_car(channel, broadcast=False, source=motion(speed_kmh=54.0)), driver_bus(channel) as bus:
        async with CanDriver(can_config(channel), Vehicle(), Freshness(), bus=bus, db=dbc) as driver:
            await wait_until(lambda: driver.state().speed.available)
            state = driver.state()
            status = driver.status()
            filters = bus.filters
    assert filters == driver.filters() and len(filters) == 8  # seven broadcast ids and 0x7E8/0x7F8
    assert (state.speed.source, state.speed.value) == (Source.OBD, pytest.approx(15.0))
    assert state.steering_wheel_angle.value is None and "never received" in state.steering_wheel_angle.reason  # type: ignore[operator]
    assert status.obd.state is ObdState.POLLING and status.obd.polled == ("vehicle_speed",)
    assert status.sent["request"] >= 2 and status.refused == {}


async def test_fine_broadcast_speed_is_preferred_over_obd(
        dbc: Database, can_config: Callable[..., Can], driver_bus: Callable[[str], AbstractContextManager[can.BusABC]],
        emulated_car: Callable[..., AbstractContextManager[EcuEmulator]], motion: Callable[..., MotionSource],
        new_channel: Callable[[], str], wait_until: Callable[..., Awaitable[float]]) -> None:
    channel = new_channel()
    with emulated_car(channel, source=motion(speed_kmh=36.0, steering_deg=-90.0, gear=Gear.D)), \
            driver_bus(channel) as bus:
        async with CanDriver(can_config(channel), Vehicle(), Freshness(), bus=bus, db=dbc) as driver:
            await wait_until(lambda: driver.obd.values.get("vehicle_speed") is not None  # type: ignore[union-attr]
                           and driver.state().gear.available)
            state = driver.state()
    assert (state.speed.source, state.speed.value) == (Source.BROADCAST, pytest.approx(10.0))
    assert state.steering_wheel_angle.value == pytest.approx(math.radians(-90.0))
    assert state.road_wheel_angle.value == pytest.approx(math.radians(-6.0))
    assert state.gear.value is Gear.D and state.raw.speed_obd_kmh == 36.0


async def test_an_ecu_that_never_answers_leaves_the_broadcast_and_says_so(
        dbc: Database, can_config: Callable[..., Can], driver_bus: Callable[[str], AbstractContextManager[can.BusABC]],
        emulated_car: Callable[..., AbstractContextManager[EcuEmulator]], motion: Callable[..., MotionSource],
        new_channel: Callable[[], str], wait_until: Callable[..., Awaitable[float]]) -> None:
    channel = new_channel()
    with emulated_car(channel, ecus=[EcuConfig(silent=True)], source=motion(speed_kmh=10.8)), \
            driver_bus(channel) as bus:
        async with CanDriver(can_config(channel, timeout_s=0.1), Vehicle(), Freshness(), bus=bus, db=dbc) as driver:
            await wait_until(lambda: driver.status().obd.state is ObdState.NO_ANSWER and driver.state().speed.available)
            state = driver.state()
            status = driver.status()
    assert (state.speed.source, state.speed.value) == (Source.BROADCAST, pytest.approx(3.0, abs=0.01))
    assert status.obd.timeouts >= 1 and "no answer" in (status.obd.last_error or "")


async def test_with_neither_source_fresh_the_state_says_why(
        dbc: Database, can_config: Callable[..., Can], driver_bus: Callable[[str], AbstractContextManager[can.BusABC]],
        emulated_car: Callable[..., AbstractContextManager[EcuEmulator]], new_channel: Callable[[], str],
        wait_until: Callable[..., Awaitable[float]]) -> None:
    channel = new_channel()
    with emulated_car(channel, ecus=[EcuConfig(silent=True)], broadcast=False), driver_bus(channel) as bus:
        async with CanDriver(can_config(channel, timeout_s=0.1), Vehicle(), Freshness(), bus=bus, db=dbc) as driver:
            await wait_until(lambda: driver.status().obd.state is ObdState.NO_ANSWER)
            state = driver.state()
    assert state.speed.value is None and state.speed.source is None
    assert "0x215): never received" in state.speed.reason  # type: ignore[operator]
    assert "OBD no_answer" in state.speed.reason  # type: ignore[operator]


async def test_garbage_and_wrong_lengths_are_counted_and_polling_goes_on(
        dbc: Database, can_config: Callable[..., Can], driver_bus: Callable[[str], AbstractContextManager[can.BusABC]],
        emulated_car: Callable[..., AbstractContextManager[EcuEmulator]], motion: Callable[..., MotionSource],
        new_channel: Callable[[], str], wait_until: Callable[..., Awaitable[float]]) -> None:
    channel = new_channel()
    garbage = [bytes.fromhex(h)
               for h in ("", "FF", "0841", "1005410D", "F0F0F0F0F0F0F0F0", "03410D", "02410D", "037F01")]
    with emulated_car(channel, broadcast=False, source=motion(speed_kmh=36.0)), driver_bus(channel) as bus, \
            can.Bus(interface="virtual", channel=channel) as noise:
        async with CanDriver(can_config(channel), Vehicle(), Freshness(), bus=bus, db=dbc) as driver:
            await wait_until(lambda: driver.status().obd.state is ObdState.POLLING)
            for data in garbage:
                noise.send(can.Message(arbitration_id=0x7E8, data=data, is_extended_id=False))
            noise.send(can.Message(arbitration_id=0x418, data=bytes(8), is_extended_id=False))  # 8, not 7
            noise.send(can.Message(arbitration_id=0x236, data=bytes(8), is_extended_id=False))  # bad CRC
            answers = driver.status().obd.answers
            await wait_until(lambda: driver.status().obd.answers >= answers + 3)
            state = driver.state()
            status = driver.status()
    assert status.obd.frame_errors >= 5 and status.obd.state is ObdState.POLLING
    assert status.broadcast.length_errors[0x418] == 1 and status.broadcast.crc_errors == 1
    assert status.bad_frames == 2
    assert (state.speed.source, state.speed.value) == (Source.OBD, pytest.approx(10.0))


async def test_listen_only_sends_nothing(dbc: Database, can_config: Callable[..., Can],
                                         driver_bus: Callable[[str], AbstractContextManager[can.BusABC]],
                                         emulated_car: Callable[..., AbstractContextManager[EcuEmulator]],
                                         motion: Callable[..., MotionSource], new_channel: Callable[[], str]) -> None:
    channel = new_channel()
    with emulated_car(channel, source=motion(speed_kmh=36.0)), driver_bus(channel) as bus, \
            can.Bus(interface="virtual", channel=channel) as spy:
        spy.set_filters([{"can_id": 0x7C0, "can_mask": 0x7C0, "extended": False}])  # 0x7C0..0x7FF
        async with CanDriver(can_config(channel, listen_only=True), Vehicle(), Freshness(), bus=bus, db=dbc) as driver:
            await asyncio.sleep(0.5)
            state = driver.state()
            status = driver.status()
        assert spy.recv(timeout=0.2) is None
    assert status.obd.state is ObdState.LISTEN_ONLY and status.sent == {"request": 0, "flow_control": 0}
    assert state.speed.source is Source.BROADCAST


async def test_in_listen_only_can_isotp_sends_no_flow_control(new_channel: Callable[[], str],
                                                              wait_until: Callable[..., Awaitable[float]]) -> None:
    channel = new_channel()
    with can.Bus(interface="virtual", channel=channel) as raw, can.Bus(interface="virtual", channel=channel) as ecu:
        guarded = GuardedBus(raw, TransmitPolicy(listen_only=True))
        notifier = can.Notifier(guarded, [], timeout=0.05)
        payloads: list[bytes] = []
        link = IsoTpLink(guarded, notifier, 0x7E8, lambda _id, p: payloads.append(p), lambda _id, m: None,
                         listen_only=True)
        link.start()
        try:
            ecu.send(can.Message(arbitration_id=0x7E8, data=bytes.fromhex("100A4100BE3FA813"), is_extended_id=False))
            assert ecu.recv(timeout=0.5) is None  # no flow control came back
            ecu.send(can.Message(arbitration_id=0x7E8, data=bytes.fromhex("210D1E0000000000"), is_extended_id=False))
            await wait_until(lambda: bool(payloads), 5.0)
        finally:
            link.stop()
            notifier.stop()
            guarded.release()
    assert payloads == [bytes.fromhex("4100BE3FA8130D1E0000")]
    assert guarded.refused == {} and guarded.sent == {"request": 0, "flow_control": 0}


async def test_ecus_without_vehicle_speed_are_reported_unsupported(
        dbc: Database, can_config: Callable[..., Can], driver_bus: Callable[[str], AbstractContextManager[can.BusABC]],
        emulated_car: Callable[..., AbstractContextManager[EcuEmulator]], new_channel: Callable[[], str],
        wait_until: Callable[..., Awaitable[float]]) -> None:
    channel = new_channel()
    with emulated_car(channel, ecus=[EcuConfig(pids={0x05: b"\x5a"})]), driver_bus(channel) as bus:
        config = can_config(channel, pids=("vehicle_speed", "coolant_temperature"))
        async with CanDriver(config, Vehicle(), Freshness(), bus=bus, db=dbc) as driver:
            await wait_until(lambda: "coolant_temperature" in driver.obd.values)  # type: ignore[union-attr]
            status = driver.status()
            state = driver.state()
    assert status.obd.state is ObdState.UNSUPPORTED and status.obd.polled == ("coolant_temperature",)
    assert driver.obd.values["coolant_temperature"][0] == 50.0  # type: ignore[union-attr]
    assert state.speed.source is Source.BROADCAST


async def test_waiting_follows_the_clock_it_is_given() -> None:
    from daemon.core.clock import ManualClock
    from drivers.obd2.client import _wait_event

    clock = ManualClock()
    event = asyncio.Event()
    waiter = asyncio.create_task(_wait_event(event, 1.0, clock))
    await asyncio.sleep(0.05)
    assert not waiter.done()  # real time passes, the manual clock does not
    clock.advance(1.0)
    await asyncio.wait_for(waiter, 1.0)
    event.set()
    await asyncio.wait_for(_wait_event(event, 100.0, clock), 1.0)  # a set event ends the wait at once
