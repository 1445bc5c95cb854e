"""A live drive of the emulated car recorded as `run --record` records it, and the daemon run on a HIL replay.

    drive = await record_live_drive(tmp_path / "drive.mcap", seconds=2.5)   # drive.decisions, drive.log_path
    decisions, replay = await daemon_on_replay(drive.log_path, config, HilOptions())

The live run is `sim.rig.EmulatedCar` (the lidar emulators on loopback, the ECU emulator on a private
`virtual` CAN channel) and the unchanged `NavDaemon`; a loopback TCP proxy in front of each emulator hands
every byte the daemon reads to `daemon.recording.Recorder` with its receive time and connection number, and a
second handle on the CAN channel records every frame on the bus; each decision is recorded on its Zenoh key.
The replay run is `HilReplay` serving that log, and a fresh `NavDaemon` on `replay.daemon_config()`.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import msgspec
from replaykit import until

from calibration import machine_slowdown
from daemon.core.clock import SystemClock
from daemon.core.config import AppConfig, load_config
from daemon.core.config.loader import dump_config
from daemon.recording.format import CanChannel, LidarChannel
from daemon.recording.reader import DriveLog
from daemon.recording.recorder import Recorder
from daemon.replay.hil import HilOptions, HilReplay, can_output_for
from daemon.runtime import messages as m
from daemon.runtime.navigator import Navigator
from daemon.service.daemon import NavDaemon
from daemon.service.notify import Notifier
from ports import free_port
from sim.rig import EmulatedCar, Scenario

ROOT = Path(__file__).resolve().parents[2]
DECISION_KEY = "atlascar2/decision"
_channels = itertools.count()


def private_config(base: AppConfig | None = None) -> AppConfig:
    """config/loopback.yaml (or `base`) on free ports, a CAN channel of its own, a free Zenoh port."""
    config = base or load_config(ROOT / "config" / "loopback.yaml")
    sensors = {name: s.model_copy(update={"port": free_port()}) for name, s in config.sensors.items()}
    can_section = config.can.model_copy(update={"channel": f"hil-drive-{next(_channels)}"})
    zenoh = config.zenoh.model_copy(update={"listen": (f"tcp/127.0.0.1:{free_port()}",)})
    return config.model_copy(update={"sensors": sensors, "can": can_section, "zenoh": zenoh})


class _Proxy:
    """127.0.0.1:port -> the emulator; what the emulator sends is recorded as the daemon receives it."""

    def __init__(self, sensor: str, upstream: int, recorder: Recorder) -> None:
        self.sensor, self.upstream, self.recorder = sensor, upstream, recorder
        self.clock = SystemClock()
        self.connections = itertools.count(1)
        self.tasks: list[asyncio.Task[None]] = []
        self.server: asyncio.base_events.Server | None = None
        self.port = 0

    async def start(self) -> int:
        self.server = await asyncio.start_server(self._handle, "127.0.0.1", 0)
        self.port = self.server.sockets[0].getsockname()[1]
        return self.port

    async def _pump(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, record: int | None) -> None:
        try:
            while data := await reader.read(65536):
                if record is not None:
                    self.recorder.record_lidar(self.sensor, data, self.clock.monotonic_ns(), connection=record)
                writer.write(data)
                await writer.drain()
        except (ConnectionError, OSError):
            pass
        finally:
            writer.close()

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        up_reader, up_writer = await asyncio.open_connection("127.0.0.1", self.upstream)
        self.tasks.append(asyncio.create_task(self._pump(reader, up_writer, None)))
        self.tasks.append(asyncio.create_task(self._pump(up_reader, writer, next(self.connections))))

    async def stop(self) -> None:
        if self.server is not None:
            self.server.close()
            await self.server.wait_closed()
        for task in self.tasks:
            task.cancel()
        await asyncio.gather(*self.tasks, return_exceptions=True)


class _CanTap(can.Listener):
    def __init__(self, recorder: Recorder, bus: str) -> None:
        self.recorder, self.bus, self.clock = recorder, bus, SystemClock()

    def on_message_received(self, msg: can.Message) -> None:
        self.recorder.record_can(self.bus, msg, self.clock.monotonic_ns())


@dataclass
class LiveDrive:
    config: AppConfig
    log_path: Path
    decisions: list[m.Decision] = field(default_factory=list)


def _collector(into: list[m.Decision], recorder: Recorder | None = None) -> Callable[[str, m.Message], None]:
    clock = SystemClock()

    def on_output(key: str, message: m.Message) -> None:
        if key == "decision":
            assert isinstance(message, m.Decision)
            into.append(message)
            if recorder is not None:
                recorder.record_json(DECISION_KEY, msgspec.json.encode(message), clock.monotonic_ns())
    return on_output


@contextlib.asynccontextmanager
async def _daemon(config: AppConfig, on_output: Callable[[str, m.Message], None]) -> Any:
    daemon = NavDaemon(config, clock=SystemClock(), notifier=Notifier(None), on_output=on_output)
    task = asyncio.create_task(daemon.run())
    try:
        yield daemon, task
    finally:
        daemon.request_stop()
        await asyncio.wait_for(task, 10.0)  # the daemon's shutdown is bounded (2 s): this only guards the test


async def record_live_drive(path: Path, *, seconds: float) -> LiveDrive:
    """The emulated car driving `seconds` with the daemon on it, recorded (see the module docstring)."""
    config = private_config()
    await asyncio.to_thread(Navigator, config)  # the numba kernels compiled (or loaded) before the drive begins
    clock = SystemClock()
    rig = EmulatedCar(config, Scenario(faults=()), clock)
    lidars = [LidarChannel(name, s.effective_protocol, s.kind, str(s.host), s.effective_port)
              for name, s in config.sensors.items() if s.enabled]
    bus_name = str(config.can.channel)
    recorder = Recorder(path, lidars=lidars, can_buses=[CanChannel(bus_name, "virtual", bus_name)],
                        config_yaml=dump_config(config), fsync=False)
    recorder.start()
    proxies = {name: _Proxy(name, config.sensors[name].effective_port, recorder) for name in config.enabled_sensors}
    drive = LiveDrive(config, path)
    bus: can.BusABC | None = None
    notifier: can.Notifier | None = None
    await rig.start()
    try:
        sensors = {name: s.model_copy(update={"port": await proxies[name].start()}) if name in proxies else s
                   for name, s in config.sensors.items()}
        bus = can.Bus(interface="virtual", channel=bus_name)
        notifier = can.Notifier(bus, [_CanTap(recorder, bus_name)], timeout=0.05)
        async with _daemon(config.model_copy(update={"sensors": sensors}), _collector(drive.decisions, recorder)) \
                as (daemon, task):
            await until(lambda: daemon.ready or task.done(), 60.0, "the live daemon ready")
            rig.go(clock.monotonic_ns())
            await asyncio.sleep(seconds)
    finally:
        if notifier is not None:
            notifier.stop()
        if bus is not None:
            bus.shutdown()
        for proxy in proxies.values():
            await proxy.stop()
        await rig.stop()
        await asyncio.to_thread(recorder.close)
    return drive


async def daemon_on_replay(log_path: Path, config: AppConfig, options: HilOptions, *,
                           after_s: float = 0.3) -> tuple[list[m.Decision], HilReplay, dict[str, int]]:
    """The unchanged daemon on a HIL replay of `log_path`: its decisions until `after_s` after the end, the
    replay, and the scans each of the daemon's lidar links decoded."""
    replay = HilReplay(DriveLog.open(log_path), config, options, can_output_for(config))
    decisions: list[m.Decision] = []
    await replay.start()
    try:
        async with _daemon(replay.daemon_config(), _collector(decisions)) as (daemon, _):
            await asyncio.wait_for(replay.run(), 60 * machine_slowdown())
            await asyncio.sleep(after_s)
            scans = {name: link.scans for name, link in daemon.links.items()}
    finally:
        await replay.close()
    return decisions, replay, scans
