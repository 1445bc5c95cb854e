"""The driver in this process against the ECU emulator in another, over socketcand on 127.0.0.1: what a laptop
without SocketCAN runs (`python -m drivers.obd2.emulator --serve-socketcand ...` and a daemon configured with
`can.interface: socketcand`).

Protocol timeouts are the car's multiplied by the machine's slowdown (calibration.machine_slowdown), as in the
vcan tests; the network guard fails a test that reaches anything but loopback.
"""

from __future__ import annotations

import asyncio
import json
import math
from collections.abc import Awaitable, Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import can
import pytest

from calibration import machine_slowdown
from daemon.cli import main
from daemon.core.config.schema import Can, Freshness, Obd, Vehicle
from drivers.obd2.bus import open_bus
from drivers.obd2.client import ObdState
from drivers.obd2.driver import CanDriver
from drivers.obd2.errors import SocketcandError
from drivers.obd2.state import Gear, Source
from ecu_process import EcuProcess, ecu_emulator

ROOT = Path(__file__).resolve().parents[2]
SLOWDOWN = machine_slowdown()
ANSWER_TIMEOUT_S = min(5.0, 0.5 * SLOWDOWN)
PERIOD_SCALE = max(1.0, SLOWDOWN / 8)
FRESHNESS = Freshness(speed_s=min(5.0, 0.5 * PERIOD_SCALE), steering_s=min(5.0, 0.5 * PERIOD_SCALE),
                      gear_s=min(5.0, 0.5 * PERIOD_SCALE))
STATE_TIMEOUT_S = 30.0 + 10 * ANSWER_TIMEOUT_S
pytestmark = pytest.mark.timeout(120 + 2 * STATE_TIMEOUT_S)


@pytest.fixture(autouse=True)
def _no_discovery(monkeypatch: pytest.MonkeyPatch) -> None:
    """python-can's socketcand beacon discovery (UDP 42000 on every interface) must never run on our path."""
    def refuse(*_: object, **__: object) -> None:
        raise AssertionError("socketcand beacon discovery was started")

    monkeypatch.setattr("can.interfaces.socketcand.socketcand.detect_beacon", refuse)


@contextmanager
def emulator(*args: str) -> Iterator[EcuProcess]:
    """The emulator on a virtual bus in its own process, served over socketcand on a free port."""
    with ecu_emulator("--flow-control-timeout", str(ANSWER_TIMEOUT_S), "--period-scale", str(PERIOD_SCALE),
                      *args) as emulated:
        yield emulated


def config(port: int, pids: tuple[str, ...] = ("vehicle_speed",)) -> Can:
    obd = Obd(timeout_s=ANSWER_TIMEOUT_S, multi_frame_timeout_s=ANSWER_TIMEOUT_S, poll_hz=5.0, probe_retry_s=1.0,
              pids=pids)
    return Can(interface="socketcand", channel="atlascar2", host="127.0.0.1", port=port, obd=obd)


def test_broadcast_and_multi_frame_obd_from_another_process(wait_until: Callable[..., Awaitable[float]]) -> None:
    pids = ("vehicle_speed", "coolant_temperature", "control_module_voltage", "ambient_air_temperature")

    async def run(cfg: Can) -> tuple[object, object]:
        async with CanDriver(cfg, Vehicle(steering_ratio=15.0), FRESHNESS) as driver:
            await wait_until(lambda: driver.status().obd.state is ObdState.POLLING
                             and "control_module_voltage" in driver.obd.values  # type: ignore[union-attr]
                             and driver.state().gear.available and driver.state().speed.available,
                             STATE_TIMEOUT_S, lambda: f"{driver.state()}; {driver.status()}")
            return driver.state(), driver.status()

    with emulator("--speed-kmh", "36", "--steering-deg", "-45", "--gear", "D",
                  "--pids", "0x0D", "0x05", "0x42", "0x46") as emulated:
        state, status = asyncio.run(run(config(emulated.port, pids)))
    print(f"slowdown x{SLOWDOWN:.1f}: OBD-II {status.obd.as_dict()}; broadcast {status.broadcast.as_dict()}")  # type: ignore[attr-defined]
    assert (state.speed.source, state.speed.value) == (Source.BROADCAST, pytest.approx(10.0))  # type: ignore[attr-defined]
    assert state.steering_wheel_angle.value == pytest.approx(math.radians(-45.0))  # type: ignore[attr-defined]
    assert state.gear.value is Gear.D and state.raw.speed_obd_kmh == 36.0  # type: ignore[attr-defined]
    # four PIDs in one answer make a multi-frame ISO-TP answer: its flow control went out through socketcand
    assert {0x05, 0x0D, 0x42, 0x46} <= status.obd.supported[0x7E8]  # type: ignore[attr-defined]
    assert status.sent["flow_control"] >= 1 and status.refused == {}  # type: ignore[attr-defined]
    assert status.broadcast.crc_errors == 0 and status.bad_frames == 0  # type: ignore[attr-defined]
    assert set(status.broadcast.frames) == {0x200, 0x208, 0x210, 0x215, 0x236, 0x412, 0x418}  # type: ignore[attr-defined]


# The notifier's thread ends on the error and python-can re-raises it there (as for any bus failure in loop mode).
@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
def test_when_the_emulator_goes_away_the_driver_says_so_and_its_data_goes_stale(
        wait_until: Callable[..., Awaitable[float]]) -> None:
    """python-can's client alone would not notice (it spins on the closed socket); the driver is told."""
    async def run(emulated: EcuProcess) -> tuple[object, object]:
        cfg = config(emulated.port)
        async with CanDriver(cfg, Vehicle(), FRESHNESS) as driver:
            await wait_until(lambda: driver.state().speed.available, STATE_TIMEOUT_S, lambda: f"{driver.status()}")
            emulated.stop()
            await wait_until(lambda: not driver.state().speed.available and driver.status().last_error,
                             STATE_TIMEOUT_S, lambda: f"{driver.state()}; {driver.status()}")
            return driver.state(), driver.status()

    with emulator("--speed-kmh", "20", "--ecus") as emulated:
        state, status = asyncio.run(run(emulated))
    assert "the socketcand server closed the connection" in status.last_error  # type: ignore[attr-defined]
    assert state.speed.value is None and "s old" in state.speed.reason  # type: ignore[attr-defined]


def test_can_dump_reads_the_emulator_over_socketcand(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with emulator("--speed-kmh", "54", "--gear", "D") as emulated:
        port = emulated.port
        path = tmp_path / "socketcand.yaml"
        path.write_text(f"can:\n  interface: socketcand\n  channel: atlascar2\n  host: 127.0.0.1\n  port: {port}\n"
                        f"  dbc: {ROOT / 'config' / 'imiev.dbc'}\n  obd:\n    timeout_s: {ANSWER_TIMEOUT_S}\n"
                        f"freshness:\n  speed_s: {FRESHNESS.speed_s}\n  steering_s: {FRESHNESS.steering_s}\n"
                        f"  gear_s: {FRESHNESS.gear_s}\n")
        code = main(["can-dump", "--config", str(path), "--json", "--every", "0.25",
                     "--duration", str(2.0 * PERIOD_SCALE)])
    assert code == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert any(line.get("speed_mps") == pytest.approx(15.0) and line.get("speed_source") == "broadcast"
               for line in lines), lines


def test_no_server_is_one_clear_error_not_a_ten_second_spin() -> None:
    import socket
    with socket.socket() as placeholder:
        placeholder.bind(("127.0.0.1", 0))
        port = placeholder.getsockname()[1]
    with pytest.raises(SocketcandError, match=f"no socketcand server at 127.0.0.1:{port}"):
        open_bus(config(port))


def test_the_bus_python_can_opens_is_its_socketcand_client() -> None:
    """Not a reimplementation: the daemon's bus is python-can's class (with the fixes of SocketcandBus)."""
    from can.interfaces.socketcand.socketcand import SocketCanDaemonBus

    from drivers.obd2.socketcand.client import SocketcandBus
    assert issubclass(SocketcandBus, SocketCanDaemonBus) and issubclass(SocketcandBus, can.BusABC)
