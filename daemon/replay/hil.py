"""Hardware-in-the-loop replay: a drive log served as the car, to an unchanged `atlascar2 run`.

    replay = HilReplay(log, config, options, can_output_for(config))   # config: the daemon's (ports, bus)
    await replay.start()                                # emulators listen, the CAN bus is open (and served)
    write_daemon_config(replay.daemon_config(), path)   # where the daemon finds them
    report = await replay.run(stop)                     # waits for the daemon, plays the window, returns
    await replay.close()

    exit_code = await run_hil_command(log_path, config_path, HilOptions(speed=2.0), progress=True)  # the CLI

Each recorded lidar is served by its device's emulator on 127.0.0.1 (`drivers.sick.*.emulator`), which
answers the daemon's start-up exchange as the device does and then streams the recorded scans, each when
its replay instant plays (`daemon.replay.sources.PacedScans`), restamped with the emulator's clock and
counters as a device stamps them; before the first of them, the window's first scan is held
(`daemon.replay.hold.HeldStart`). The recorded CAN frames go onto a python-can bus at their times
(`daemon.replay.output`: `vcan*` or `virtual`, the latter served over socketcand on loopback for a daemon in
another process; never a car's bus). With `wait` (the default) the log starts playing once the daemon
streams from every emulator and its start-up exchange is over (and, when serving socketcand, it has
connected), so that its start-up does not eat the beginning of the drive. `control` pauses and resumes
(`daemon.replay.control`). docs/replay.md.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from daemon.core.clock import NS_PER_S, Clock, SystemClock
from daemon.core.config import AppConfig
from daemon.recording.format import LidarChannel, can_topic, lidar_topic
from daemon.recording.reader import DriveLog
from daemon.replay.control import PlayControl
from daemon.replay.errors import ReplaySetupError
from daemon.replay.hold import HeldStart
from daemon.replay.output import CanOutput, can_output_for, is_loopback
from daemon.replay.streams import kind_of, recorded_ldmrs_facts, recorded_scans
from daemon.replay.timeline import Timeline, Window

log = logging.getLogger(__name__)

BATCH_NS = 500_000
"""CAN frames due within this of each other are sent together, without sleeping between them."""
POLL_S = 0.05
READY_QUIET_NS = 300_000_000
"""The daemon has finished its start-up exchange with an emulator once it streams and has sent nothing for
this long (the LMS1xx login and writes, the LD-MRS parameter reads come in quick succession)."""
SOCKETCAND_SETTLE_NS = 300_000_000
"""A socketcand client in raw mode gets no frames for the server's handshake quiet (0.2 s): the replay starts
after this, so that none of the first frames are withheld from it."""


@dataclass(frozen=True)
class HilOptions:
    """How a HIL replay plays (`atlascar2 replay LOG` without `--fast`)."""

    speed: float = 1.0
    """Replay time per wall time: 2.0 plays a drive in half its time (the recorded gaps shrink alike)."""
    start_s: float | None = None
    """Seconds from the log's first message where the window starts (default: the start)."""
    end_s: float | None = None
    """Seconds from the log's first message where the window ends (default: the end)."""
    loop: bool = False
    """Play the window again and again until stopped."""
    wait: bool = True
    """Start playing once the daemon streams from every emulator (and has connected to socketcand)."""
    can_bus: str | None = None
    """The log's CAN bus to play (default: the configuration's channel, or the log's only bus)."""
    serve_socketcand: tuple[str, int] | None = None
    """Serve the replayed bus over socketcand on this loopback endpoint (a daemon in another process)."""
    overrides: tuple[str, ...] = ()
    """`--set KEY.PATH=VALUE` changes to the configuration (`daemon.replay.config`)."""
    daemon_config_out: Path | None = None
    """Where to write the configuration the daemon runs with (default: a file in the temporary directory,
    removed at the end)."""


@dataclass
class HilReport:
    scans_sent: Counter[str] = field(default_factory=Counter)
    scans_skipped: Counter[str] = field(default_factory=Counter)
    scans_held: Counter[str] = field(default_factory=Counter)
    """The window's first scan, sent while waiting for the daemon (`HeldStart`)."""
    can_frames: int = 0
    loops: int = 0
    notes: list[str] = field(default_factory=list)

    def summary(self) -> str:
        lidars = ", ".join(f"{n} {c} scans" + (f" ({self.scans_skipped[n]} skipped)" if self.scans_skipped[n]
                                               else "") for n, c in sorted(self.scans_sent.items()))
        return f"replayed {lidars or 'no lidar'}; {self.can_frames} CAN frames; {self.loops + 1} pass(es)"


class HilReplay:
    """Emulators and a CAN player on one event loop, on one `Timeline`."""

    def __init__(self, log: DriveLog, config: AppConfig, options: HilOptions, can_output: CanOutput, *,
                 clock: Clock | None = None) -> None:
        self.log = log
        self.config = config
        self.options = options
        self.can_output = can_output
        self.clock: Clock = clock or SystemClock()
        self.window = Window.of(log, options.start_s, options.end_s)
        self.timeline = Timeline(self.window, speed=options.speed, loop=options.loop)
        self.report = HilReport()
        self.emulators: dict[str, Any] = {}
        self.sources: dict[str, Any] = {}
        self.held: dict[str, HeldStart] = {}
        self.ports: dict[str, int] = {}
        self.can_topic = self._choose_can_topic()
        self._bus: can.BusABC | None = None
        self._served_bus: can.BusABC | None = None
        self._server: Any = None
        self._player: asyncio.Task[None] | None = None
        self._socketcand_raw_ns: int | None = None
        self.started_ns: int | None = None
        """When the window began to play (the clock's monotonic ns; None before)."""
        self.control = PlayControl()
        """Pause and resume (`daemon.replay.control`): the timeline holds while paused."""
        self.control.subscribe(self._on_pause)

    # ----------------------------------------------------------------------------------------- set-up
    def _choose_can_topic(self) -> str | None:
        buses = sorted(info.can().bus for info in self.log.channels().values() if info.kind == "can")
        wanted = self.options.can_bus
        if wanted is not None:
            if wanted not in buses:
                raise ReplaySetupError(f"--bus {wanted}: the log's CAN buses are {', '.join(buses) or 'none'}")
            return can_topic(wanted)
        if not buses:
            return None
        if self.config.can.channel in buses:
            return can_topic(self.config.can.channel)
        if len(buses) == 1:
            return can_topic(buses[0])
        raise ReplaySetupError(f"the log has CAN buses {', '.join(buses)}: choose one with --bus")

    def served_sensors(self) -> dict[str, LidarChannel]:
        """The log's lidars that the configuration has (enabled), by name; the others are noted."""
        recorded = self.log.lidars()
        served = {}
        for name, channel in recorded.items():
            sensor = self.config.sensors.get(name)
            if sensor is None or not sensor.enabled:
                self.report.notes.append(f"{name}: recorded, but not an enabled sensor of the configuration: "
                                         "not served")
                continue
            recorded_kind = kind_of(channel, channel.protocol)
            if recorded_kind is not None and recorded_kind != sensor.kind:
                raise ReplaySetupError(f"sensors.{name}.kind is {sensor.kind}, but the log's {name} stream is an "
                                       f"{recorded_kind}'s ({channel.protocol or 'protocol unknown'}): give the "
                                       "configuration the log was recorded with")
            served[name] = channel
        for name in self.config.enabled_sensors:
            if name not in recorded:
                self.report.notes.append(f"{name}: in the configuration, but the log has no stream of it")
        return served

    async def start(self) -> None:
        """Serve every recorded sensor's emulator and open the CAN output (ReplaySetupError if a port or the bus
        cannot be had)."""
        try:
            for name, channel in self.served_sensors().items():
                await self._serve(name, channel)
            if self.can_topic is not None:
                await self._open_can()
        except BaseException:
            await self.close()
            raise

    async def _serve(self, name: str, channel: LidarChannel) -> None:
        from daemon.replay.sources import PacedScans

        sensor = self.config.sensors[name]
        host = str(sensor.host)
        port = sensor.effective_port if is_loopback(host) else 0
        window, topic = self.window, lidar_topic(name)

        def scans() -> Any:
            return recorded_scans(self.log.messages(start_ns=window.start_ns, end_ns=window.end_ns, topics=[topic]),
                                  channel)

        source = PacedScans(scans, self.timeline)
        first = next(scans(), None)
        held = HeldStart(source, None if first is None else first.scan, self.timeline, self.clock)
        emulator: Any
        if sensor.kind == "lms1xx":
            from drivers.sick.lms.emulator import LmsEmulator

            emulator = LmsEmulator(held, framing=sensor.effective_protocol,  # type: ignore[arg-type]  # CoLa
                                   host="127.0.0.1", port=port, clock=self.clock)
        else:
            from drivers.sick.ldmrs.emulator import LdmrsEmulator

            facts = recorded_ldmrs_facts(self.log.messages(topics=[topic]), channel)
            emulator = LdmrsEmulator(held, host="127.0.0.1", port=port, clock=self.clock,
                                     beam_tilt_rad=facts.beam_tilt_rad or 0.0, status=facts.status)
            # the mirror side is the recording's: alternating it here would flip every elevation of a tilted
            # beam whenever the number of held scans before the recorded ones is odd
            emulator.recorded_mirror_side = True
            if facts.beam_tilt_rad is None:
                self.report.notes.append(f"{name}: the log holds no beam tilt (no recorded start-up): the emulator "
                                         "says 0")
        held.period_s = lambda: float(emulator.period_s)
        emulator.pacer = held.due_after
        try:
            self.ports[name] = await emulator.start()
        except OSError as exc:
            raise ReplaySetupError(f"cannot serve {name} on 127.0.0.1:{port}: {exc.strerror or exc}") from None
        self.emulators[name], self.sources[name], self.held[name] = emulator, source, held
        if source.exhausted:
            self.report.notes.append(f"{name}: no scan in the window")

    async def _open_can(self) -> None:
        output = self.can_output
        try:
            self._bus = can.Bus(interface=output.interface, channel=output.channel, receive_own_messages=False)
        except (can.CanError, OSError, ValueError) as exc:
            raise ReplaySetupError(f"cannot open CAN bus {output.interface}:{output.channel}: {exc}") from None
        if output.serve is not None:
            from drivers.obd2.errors import SocketcandError
            from drivers.obd2.socketcand.server import SocketcandServer

            self._served_bus = can.Bus(interface="virtual", channel=output.channel)
            server = SocketcandServer(self._served_bus, output.channel, output.serve[0], output.serve[1])
            try:
                self._server = await server.start()
            except (SocketcandError, OSError) as exc:
                raise ReplaySetupError(f"cannot serve socketcand on {output.serve[0]}:{output.serve[1]}: "
                                       f"{exc}") from None

    def daemon_config(self) -> AppConfig:
        """The daemon's configuration with every served sensor on its emulator and CAN on the output; sensors
        without a recorded stream and away from loopback are disabled (a replay never sends a daemon to a
        car's network)."""
        sensors = {}
        for name, sensor in self.config.sensors.items():
            if name in self.ports:
                sensors[name] = sensor.model_copy(update={"host": "127.0.0.1", "port": self.ports[name]})
            elif sensor.enabled and not is_loopback(str(sensor.host)):
                sensors[name] = sensor.model_copy(update={"enabled": False})
            else:
                sensors[name] = sensor
        output = self.can_output
        if output.serve is not None:
            can_update: dict[str, Any] = {"interface": "socketcand", "channel": output.channel,
                                          "host": output.serve[0], "port": self.socketcand_port}
        else:
            can_update = {"interface": output.interface, "channel": output.channel, "host": None, "port": None}
        daemon = self.config.daemon
        if daemon.trigger is not None and not sensors[daemon.trigger].enabled:
            daemon = daemon.model_copy(update={"trigger": None})
        return self.config.model_copy(update={"sensors": sensors, "can": self.config.can.model_copy(update=can_update),
                                              "daemon": daemon})

    @property
    def socketcand_port(self) -> int | None:
        return None if self._server is None else int(self._server.port)

    # ------------------------------------------------------------------------------------------ running
    def clients_ready(self) -> bool:
        """The daemon streams from every emulator and has been quiet on each for `READY_QUIET_NS` (its start-up
        exchange is over), and, when serving socketcand, has been connected in raw mode for
        `SOCKETCAND_SETTLE_NS`."""
        now = self.clock.monotonic_ns()
        for emulator in self.emulators.values():
            if emulator.streaming_clients == 0:
                return False
            if emulator.last_request_ns is not None and now - emulator.last_request_ns < READY_QUIET_NS:
                return False
        if self._server is not None:
            if not any(client.state == "raw" for client in self._server.status().clients):
                self._socketcand_raw_ns = None
                return False
            if self._socketcand_raw_ns is None:
                self._socketcand_raw_ns = now
            return now - self._socketcand_raw_ns >= SOCKETCAND_SETTLE_NS
        return True

    def waiting_for(self) -> str:
        """What the replay still waits for, in words (the progress bar's text before the start)."""
        missing = [name for name, emulator in self.emulators.items() if emulator.streaming_clients == 0]
        if missing:
            return "waiting for the daemon to connect to " + ", ".join(sorted(missing))
        return "waiting for the daemon's start-up to finish"

    def _on_pause(self, paused: bool) -> None:
        now = self.clock.monotonic_ns()
        if paused:
            self.timeline.pause(now)
        else:
            self.timeline.resume(now)

    async def run(self, stop: asyncio.Event | None = None, *, tick: Callable[[], None] | None = None) -> HilReport:
        """Wait for the daemon (with `wait`), play the window (looping: until `stop`), and return the report.
        `tick` is called about every 50 ms (the progress bar)."""
        stop = stop or asyncio.Event()
        while self.options.wait and not self.clients_ready() and not stop.is_set():
            if tick is not None:
                tick()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), POLL_S)
        if stop.is_set():
            return self._final_report()
        now = self.clock.monotonic_ns()
        self.timeline.start(now)
        self.started_ns = now
        if self.control.paused:
            self.timeline.pause(now)
        if self._bus is not None:
            self._player = asyncio.create_task(self._play_can(), name="replay-can")
        while not stop.is_set():
            if tick is not None:
                tick()
            now = self.clock.monotonic_ns()
            if self.timeline.finished(now) and (self._player is None or self._player.done()):
                break
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), POLL_S)
        if self._player is not None and self._player.done() and not self._player.cancelled() \
                and self._player.exception() is not None:
            raise self._player.exception()  # type: ignore[misc]  # checked just above
        return self._final_report()

    def _final_report(self) -> HilReport:
        for name, source in self.sources.items():
            self.report.scans_sent[name] = source.sent
            self.report.scans_skipped[name] = source.skipped
            self.report.scans_held[name] = self.held[name].held
        position = self.timeline.position(self.clock.monotonic_ns())
        if self.timeline.loop and position is not None:
            self.report.loops = self.timeline.loop_of(max(0, position - 1))
        return self.report

    def progress(self) -> tuple[float, float, int]:
        """(seconds into the window, the window's length, completed loops), for a progress bar."""
        position = self.timeline.position(self.clock.monotonic_ns()) or 0
        span = self.window.span_ns
        loop = self.timeline.loop_of(position)
        within = position - loop * span if self.timeline.loop else min(position, span)
        return within / NS_PER_S, span / NS_PER_S, loop

    async def _play_can(self) -> None:
        assert self._bus is not None and self.can_topic is not None
        bus, window, timeline = self._bus, self.window, self.timeline
        loop_index = 0
        while True:
            played = 0
            for frame in self.log.messages(start_ns=window.start_ns, end_ns=window.end_ns, topics=[self.can_topic]):
                due = timeline.replay_ns(frame.recv_ns, loop_index)
                target = timeline.host_ns(due)
                if target is None or target - self.clock.monotonic_ns() > BATCH_NS:
                    await timeline.sleep_until(due, self.clock.monotonic_ns)
                    _drain(bus)  # what the daemon sends (OBD-II requests) is not kept
                message = frame.message  # type: ignore[union-attr]  # CAN topic: CanFrame only
                try:
                    bus.send(_outgoing(message))
                except can.CanError as exc:
                    log.warning("replay: a CAN frame was not sent: %s", exc)
                    continue
                played += 1
                self.report.can_frames += 1
            if not timeline.loop or played == 0:
                return
            loop_index += 1

    async def close(self) -> None:
        if self._player is not None:
            self._player.cancel()
            with contextlib.suppress(BaseException):
                await self._player
            self._player = None
        for emulator in self.emulators.values():
            await emulator.stop()
        self.emulators.clear()
        if self._server is not None:
            await self._server.close()
            self._server = None
        for bus in (self._bus, self._served_bus):
            if bus is not None:
                bus.shutdown()
        self._bus = self._served_bus = None


def _outgoing(message: can.Message) -> can.Message:
    """The recorded frame as sent now: the same id, flags and data, stamped by the bus."""
    return can.Message(timestamp=time.time(), arbitration_id=message.arbitration_id,
                       is_extended_id=message.is_extended_id, is_remote_frame=message.is_remote_frame,
                       is_error_frame=message.is_error_frame, is_fd=message.is_fd,
                       bitrate_switch=message.bitrate_switch, error_state_indicator=message.error_state_indicator,
                       dlc=message.dlc, data=message.data, check=False)


def _drain(bus: can.BusABC) -> None:
    while bus.recv(timeout=0) is not None:
        pass


# ------------------------------------------------------------------------------------------- the command
def _say(line: str) -> None:
    print(f"atlascar2 replay: {line}", file=sys.stderr, flush=True)


def write_daemon_config(config: AppConfig, path: Path) -> Path:
    """The daemon's configuration as a YAML file that `atlascar2 run --config` loads (paths absolute)."""
    from daemon.core.config.loader import dump_config

    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(dump_config(config), encoding="utf-8")
    return path


async def run_hil_command(log_path: str | Path, config_path: str | Path | None, options: HilOptions, *,
                          interface: str | None = None, channel: str | None = None, progress: bool = True,
                          stop: asyncio.Event | None = None,
                          on_ready: Callable[[HilReplay, Path], None] | None = None) -> int:
    """`atlascar2 replay LOG [--config FILE]` without `--fast`: serve the log until it has played (or, when
    looping, until `stop`, SIGINT, SIGTERM or q), then print what was replayed. Exit codes: 0 played, 1 the
    replay failed while playing, 2 it could not start (the error says why). `on_ready(replay, path)` is called
    once the emulators listen and the daemon's configuration is written (tests start their daemon there)."""
    import signal
    import tempfile

    from daemon.core.errors import ConfigError
    from daemon.recording.errors import RecordingError
    from daemon.replay.config import replay_config
    from daemon.replay.control import terminal_keys
    from daemon.replay.progress import ReplayProgress

    try:
        log = DriveLog.open(log_path)
        config, notes = replay_config(log, None if config_path is None else str(config_path), list(options.overrides))
        output = can_output_for(config, interface=interface, channel=channel, serve=options.serve_socketcand)
        replay = HilReplay(log, config, options, output)
    except (ConfigError, ReplaySetupError, RecordingError, FileNotFoundError, ValueError) as exc:
        _say(str(exc))
        return 2
    for note in notes:
        _say(note)
    for damage in log.damage:
        _say(f"{damage} (what comes before it is replayed)")
    stop = stop or asyncio.Event()
    loop = asyncio.get_running_loop()
    handled: list[signal.Signals] = []
    for signum in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
            loop.add_signal_handler(signum, stop.set)
            handled.append(signum)
    with tempfile.TemporaryDirectory(prefix="atlascar2-replay-") as scratch:
        try:
            try:
                await replay.start()
            except ReplaySetupError as exc:
                _say(str(exc))
                return 2
            for note in replay.report.notes:
                _say(note)
            target = options.daemon_config_out or Path(scratch) / "daemon.yaml"
            path = write_daemon_config(replay.daemon_config(), target)
            _say(describe_endpoints(replay))
            if replay.can_topic is not None and output.interface == "virtual" and output.serve is None:
                _say(f"python-can's virtual bus {output.channel} exists in this process only: for `atlascar2 run` "
                     "in another process give --socketcand 127.0.0.1:29536 (or --interface socketcan --channel "
                     "vcan0)")
            _say(f"the daemon connects with: atlascar2 run --config {path}")
            if on_ready is not None:
                on_ready(replay, path)
            with terminal_keys(replay.control, stop) as keys, \
                    ReplayProgress(enabled=progress, looping=options.loop) as bar:
                if keys:
                    _say("space pauses and resumes, q stops")

                def tick() -> None:
                    if not replay.timeline.started:
                        bar.waiting(replay.waiting_for())
                        return
                    position, total, passes = replay.progress()
                    bar.update(position, total, passes, replay.control.paused, options.speed)

                report = await replay.run(stop, tick=tick if bar.active else None)
        except (can.CanError, OSError) as exc:
            _say(f"the replay failed: {exc}")
            return 1
        finally:
            await replay.close()
            for signum in handled:
                loop.remove_signal_handler(signum)
    _say(report.summary())
    return 0


def describe_endpoints(replay: HilReplay) -> str:
    """Where the replay serves what, in one line."""
    parts = [f"{name} on 127.0.0.1:{port}" for name, port in sorted(replay.ports.items())]
    output = replay.can_output
    if replay.can_topic is None:
        parts.append("no CAN frames in the log")
    elif output.serve is not None:
        parts.append(f"CAN over socketcand on {output.serve[0]}:{replay.socketcand_port} ({output.channel})")
    else:
        parts.append(f"CAN on {output.interface}:{output.channel}")
    return "serving " + "; ".join(parts)
