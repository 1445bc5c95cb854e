"""Recording in a running process (`atlascar2 run --record DIR`, `atlascar2 record`): a `Recorder` and its taps.

    rec = RecordingTap(config, path, clock=clock, config_source="atlascar2.yaml")
    rec.start()                                        # RecordingWriteError: the file cannot be created
    client_for(name, sensor, on_bytes=rec.lidar(name), ...)   # every byte each lidar sends, as read
    CanDriver(..., on_frame=rec.can_frame)             # the frames the driver receives, with its stamps
    rec.open_bus_reader()                              # or: every frame on the bus, through a reader of its own
    rec.output("atlascar2/decision", message, now_ns)  # each published message whose key is recorded
    rec.status()                                       # RecorderStatus, for health
    rec.close()                                        # in a thread: drains the queue, finishes the file

Every call on the loop is a lock and an append (`daemon.recording.recorder.Recorder`); the disk is the
writer thread's. A write error (a full disk) stops the recording and shows in `status()`: the process goes on.
"""

from __future__ import annotations

import datetime
import logging
import os
from pathlib import Path
from typing import Any

import can

from daemon.core.clock import Clock
from daemon.core.config import AppConfig, dump_config
from daemon.recording.format import can_channel_from_config, lidar_channels_from_config
from daemon.recording.recorder import Recorder, RecorderStatus
from daemon.recording.writer import Rotation
from daemon.runtime.messages import Message, encode

log = logging.getLogger(__name__)

BUS_READ_TIMEOUT_S = 0.1


def record_path(directory: Path, wall_ns: int) -> Path:
    """The first file of a recording in `directory`: `atlascar2_<UTC>.mcap`, never an existing file's name."""
    stamp = datetime.datetime.fromtimestamp(wall_ns / 1e9, tz=datetime.UTC).strftime("%Y%m%dT%H%M%SZ")
    path = directory / f"atlascar2_{stamp}.mcap"
    number = 1
    while path.exists():
        number += 1
        path = directory / f"atlascar2_{stamp}-{number}.mcap"
    return path


def rotation_of(config: AppConfig) -> Rotation:
    settings = config.recording
    max_bytes = None if settings.max_file_mb is None else int(settings.max_file_mb * 1e6)
    return Rotation(max_bytes=max_bytes, max_duration_s=settings.max_file_s)


class _BusReader(can.Listener):
    """Every frame of the bus, stamped on arrival in the notifier's thread, into the recorder."""

    def __init__(self, recorder: Recorder, bus_name: str, clock: Clock) -> None:
        self.recorder = recorder
        self.bus_name = bus_name
        self.clock = clock

    def on_message_received(self, msg: can.Message) -> None:
        self.recorder.record_can(self.bus_name, msg, self.clock.monotonic_ns())

    def on_error(self, exc: Exception) -> None:
        log.error("recording CAN reader: %s", exc)


class RecordingTap:
    """One recording of one process: the recorder, the lidar and CAN taps, the published keys it keeps."""

    def __init__(self, config: AppConfig, path: Path, *, clock: Clock, config_source: str | None = None,
                 outputs: tuple[str, ...] | None = None) -> None:
        self.config = config
        self.path = path
        self.clock = clock
        self.outputs = frozenset(config.recording.outputs if outputs is None else outputs)
        self.can_channel = can_channel_from_config(config)
        settings = config.recording
        self.recorder = Recorder(
            path, lidars=lidar_channels_from_config(config), can_buses=[self.can_channel],
            config_yaml=dump_config(config), config_source=config_source, clock="monotonic",
            start_wall_ns=clock.wall_ns(), rotation=rotation_of(config),
            chunk_interval_s=settings.chunk_interval_s, compression=settings.compression, fsync=settings.fsync,
            max_queue_bytes=int(settings.max_queue_mb * (1 << 20)), session=f"{os.getpid()}-{clock.wall_ns()}")
        self._bus: Any = None
        self._notifier: can.Notifier | None = None

    def start(self) -> None:
        """Open the first file (RecordingWriteError when it cannot be created) and start the writer."""
        self.recorder.start()
        log.info("recording to %s", self.path)

    def lidar(self, sensor: str) -> Any:
        """The `on_bytes` tap of one lidar client."""
        record = self.recorder.record_lidar

        def tap(data: bytes, recv_ns: int, connection: int) -> None:
            record(sensor, data, recv_ns, connection=connection)

        return tap

    def can_frame(self, msg: can.Message, recv_ns: int) -> None:
        """The CAN driver's `on_frame` tap."""
        self.recorder.record_can(self.can_channel.bus, msg, recv_ns)

    def open_bus_reader(self) -> None:
        """Record every frame on the bus through an unfiltered reader of its own (CanDriverError if the bus
        cannot be opened). It never sends: it is opened listen-only through the transmit guard."""
        from drivers.obd2.bus import guard_bus, open_bus

        can_config = self.config.can.model_copy(update={"listen_only": True})
        self._bus = guard_bus(open_bus(can_config, None), can_config)
        self._notifier = can.Notifier(self._bus, [_BusReader(self.recorder, self.can_channel.bus, self.clock)],
                                      timeout=BUS_READ_TIMEOUT_S)

    def output(self, key_expr: str, name: str, message: Message, now_ns: int) -> None:
        """A published message (`name` is its key after the prefix); recorded when `name` is recorded."""
        if name in self.outputs:
            self.recorder.record_json(key_expr, encode(message), now_ns)

    def status(self) -> RecorderStatus:
        return self.recorder.status()

    def close(self, timeout_s: float = 10.0) -> RecorderStatus:
        """Stop the bus reader, write what is queued and finish the file (blocking: call it in a thread)."""
        if self._notifier is not None:
            self._notifier.stop(timeout=1.0)
            self._notifier = None
        if self._bus is not None:
            self._bus.shutdown()
            self._bus = None
        status = self.recorder.close(timeout_s)
        log.info("%s", status.describe())
        return status
