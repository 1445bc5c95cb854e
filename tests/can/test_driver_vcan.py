"""The driver against the ECU emulator in another process, over a real SocketCAN vcan bus.

python-can's `virtual` bus exists only inside one process; vcan is a kernel bus that separate processes share,
with the kernel's receive filters, as on the car's can0. Runs where the kernel has a vcan interface, and in CI
inside the qemu VM (tests/harness/test_socketcan_vm.py), where everything runs ten or more times slower than
native: every protocol timeout (the OBD-II answer, ISO-TP N_Cr and N_Bs) is the car's value multiplied by the
slowdown measured on this machine (calibration.machine_slowdown), the broadcast is slowed to match, and the waits
allow a fixed number of such timeouts. Light imports only (no numba, no hypothesis).
"""

from __future__ import annotations

import asyncio
import math
import socket
import struct
import subprocess
import sys
from collections.abc import Awaitable, Callable, Iterator
from contextlib import contextmanager

import can
import pytest

from calibration import machine_slowdown
from daemon.core.config.schema import Can, Freshness, Obd, Vehicle
from drivers.obd2.bus import open_bus
from drivers.obd2.client import ObdState
from drivers.obd2.driver import CanDriver
from drivers.obd2.state import Gear, Source

SLOWDOWN = machine_slowdown()
ANSWER_TIMEOUT_S = min(5.0, 0.5 * SLOWDOWN)
"""The OBD-II answer and ISO-TP frame timeouts: 0.5 s on a native idle machine, at most the schema's 5 s."""
PERIOD_SCALE = max(1.0, SLOWDOWN / 8)
"""The real bus load (360 frames/s of the DBC's ids) costs emulator and driver about 2-3 % of a native core;
slowed down this much, it would take the emulated machine's whole CPU: the broadcast is slowed to match."""
FRESHNESS = Freshness(speed_s=min(5.0, PERIOD_SCALE), steering_s=min(5.0, PERIOD_SCALE),
                      gear_s=min(5.0, PERIOD_SCALE))
START_TIMEOUT_S = 60.0
STATE_TIMEOUT_S = 30.0 + 10 * ANSWER_TIMEOUT_S
"""Probing and the first polls take about five requests; allow ten timeouts besides."""
pytestmark = [pytest.mark.vcan, pytest.mark.timeout(120 + 2 * STATE_TIMEOUT_S)]


@contextmanager
def emulator(channel: str, *args: str) -> Iterator[subprocess.Popen[str]]:
    proc = subprocess.Popen([sys.executable, "-m", "drivers.obd2.emulator", "--interface", "socketcan",
                             "--channel", channel, "--flow-control-timeout", str(ANSWER_TIMEOUT_S),
                             "--period-scale", str(PERIOD_SCALE), *args],
                            stdout=subprocess.PIPE, stderr=None, text=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert line.startswith("emulator ready"), proc.communicate(timeout=START_TIMEOUT_S)
        proc.stdout.close()  # nothing more comes; stderr is inherited (pytest captures it), so it never fills a pipe
        yield proc
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def config(channel: str, pids: tuple[str, ...] = ("vehicle_speed",)) -> Can:
    obd = Obd(timeout_s=ANSWER_TIMEOUT_S, multi_frame_timeout_s=ANSWER_TIMEOUT_S, poll_hz=5.0, probe_retry_s=1.0,
              pids=pids)
    return Can(interface="socketcan", channel=channel, obd=obd)


def kernel_filters(bus: can.BusABC) -> list[tuple[int, int]]:
    raw = bus.socket.getsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, 256)  # type: ignore[attr-defined]
    values = struct.unpack(f"={len(raw) // 4}I", raw)
    return [(i, m & 0x7FF) for i, m in zip(values[::2], values[1::2])]


def test_broadcast_and_multi_frame_obd_over_vcan(vcan_channel: str,
                                                 wait_until: Callable[..., Awaitable[float]]) -> None:
    pids = ("vehicle_speed", "coolant_temperature", "control_module_voltage", "ambient_air_temperature")
    cfg = config(vcan_channel, pids)

    async def run() -> tuple[object, object, list[tuple[int, int]]]:
        raw = open_bus(cfg)
        try:
            async with CanDriver(cfg, Vehicle(steering_ratio=15.0), FRESHNESS, bus=raw) as driver:
                filters = kernel_filters(raw)
                await wait_until(lambda: driver.status().obd.state is ObdState.POLLING
                                 and "control_module_voltage" in driver.obd.values  # type: ignore[union-attr]
                                 and driver.state().gear.available and driver.state().speed.available,
                                 STATE_TIMEOUT_S, lambda: f"{driver.state()}; {driver.status()}")
                return driver.state(), driver.status(), filters
        finally:
            raw.shutdown()

    with emulator(vcan_channel, "--speed-kmh", "36", "--steering-deg", "-45", "--gear", "D",
                  "--pids", "0x0D", "0x05", "0x42", "0x46"):
        state, status, filters = asyncio.run(run())
    print(f"slowdown x{SLOWDOWN:.1f}, answer timeout {ANSWER_TIMEOUT_S:g} s, periods x{PERIOD_SCALE:.2f}: OBD-II "
          f"{status.obd.as_dict()}; broadcast {status.broadcast.as_dict()}")  # type: ignore[attr-defined]
    assert (0x236, 0x7FF) in filters and (0x7E8, 0x7F8) in filters and len(filters) == 8
    assert (state.speed.source, state.speed.value) == (Source.BROADCAST, pytest.approx(10.0))  # type: ignore[attr-defined]
    assert state.steering_wheel_angle.value == pytest.approx(math.radians(-45.0))  # type: ignore[attr-defined]
    assert state.road_wheel_angle.value == pytest.approx(math.radians(-3.0))  # type: ignore[attr-defined]
    assert state.gear.value is Gear.D and state.raw.speed_obd_kmh == 36.0  # type: ignore[attr-defined]
    assert status.sent["flow_control"] >= 1 and status.refused == {}  # type: ignore[attr-defined]
    # corruption never; lost frames (a counter skip) can happen when the emulated machine stalls
    assert status.broadcast.crc_errors == 0 and not status.broadcast.length_errors  # type: ignore[attr-defined]
    assert status.broadcast.frames[0x236] > 0 and status.bad_frames == 0  # type: ignore[attr-defined]


def test_obd_only_car_gives_obd_speed_over_vcan(vcan_channel: str, wait_until: Callable[..., Awaitable[float]]) -> None:
    cfg = config(vcan_channel)

    async def run() -> object:
        async with CanDriver(cfg, Vehicle(), FRESHNESS) as driver:
            await wait_until(lambda: driver.state().speed.available, STATE_TIMEOUT_S,
                             lambda: f"{driver.state()}; {driver.status()}")
            return driver.state()

    with emulator(vcan_channel, "--no-broadcast", "--speed-kmh", "72", "--ecus", "0x7E8", "0x7E9"):
        state = asyncio.run(run())
    assert (state.speed.source, state.speed.value) == (Source.OBD, pytest.approx(20.0))  # type: ignore[attr-defined]
    assert state.steering_wheel_angle.value is None  # type: ignore[attr-defined]
