"""`atlascar2 record`'s process: the lidar links with their set-up and the whole CAN bus into a drive log, no
planning and nothing published.

    session = RecordSession(config, Path("drive.mcap"), config_source="car.yaml")
    status = await session.run(duration_s=None, report=print)   # until request_stop() (SIGINT, SIGTERM)

Each enabled sensor's client (`drivers.sick.clients.client_for`, as the daemon makes it) connects, runs its
start-up exchange (the settings it writes, docs/sick.md) and streams; every byte it reads goes to the log with
its receive stamp. The CAN bus is read by an unfiltered, listen-only reader of its own (every frame on the
bus, nothing ever sent: no OBD-II polling), retried every `CAN_RETRY_S` while it cannot be opened. A write
error (a full disk) ends the session with the recorder's status `failed`.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

from daemon.core.clock import NS_PER_S, Clock, SystemClock
from daemon.core.config import AppConfig
from daemon.recording.recorder import RecorderState, RecorderStatus
from daemon.service.recording import RecordingTap
from drivers.obd2.errors import CanDriverError
from drivers.sick.clients import client_for
from drivers.sick.link import LinkState, ReceivedScan, SensorLink, StateChange

log = logging.getLogger(__name__)

CAN_RETRY_S = 2.0
REPORT_S = 1.0
LINKS_STOP_S = 1.2


class RecordSession:
    """Links and a CAN reader feeding one `RecordingTap`."""

    def __init__(self, config: AppConfig, path: Path, *, clock: Clock | None = None,
                 config_source: str | None = None) -> None:
        self.config = config
        self.clock: Clock = clock or SystemClock()
        self.tap = RecordingTap(config, path, clock=self.clock, config_source=config_source, outputs=())
        self.links: dict[str, SensorLink[Any]] = {}
        self.states: dict[str, LinkState] = {}
        self.scans: Counter[str] = Counter()
        self.can_error: str | None = None
        self._can_open = False
        self._opening: asyncio.Future[None] | None = None
        self._stop = asyncio.Event()

    def request_stop(self) -> None:
        self._stop.set()

    async def run(self, duration_s: float | None = None,
                  report: Callable[[str], None] | None = None) -> RecorderStatus:
        """Record until `request_stop()`, `duration_s`, or a write error; the file is finished on the way out.
        Raises `RecordingWriteError` when the file cannot be created."""
        self.tap.start()
        started_ns = self.clock.monotonic_ns()
        tasks: list[asyncio.Task[None]] = []
        try:
            tasks.append(asyncio.create_task(self._can(), name="record-can"))
            for name in self.config.enabled_sensors:
                sensor = self.config.sensors[name]
                options: dict[str, Any] = {"on_bytes": self.tap.lidar(name)}
                if sensor.kind == "ldmrs":
                    options["stop_measure_on_shutdown"] = sensor.stop_on_exit
                link = client_for(name, sensor, clock=self.clock, on_scan=self._on_scan, on_state=self._on_state,
                                  **options)
                self.links[name] = link
                link.start()
            deadline = None if duration_s is None else started_ns + round(duration_s * NS_PER_S)
            while not self._stop.is_set():
                if self.tap.status().state is RecorderState.FAILED:
                    break
                if deadline is not None and self.clock.monotonic_ns() >= deadline:
                    break
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._stop.wait(), REPORT_S)
                if report is not None:
                    report(self.line(started_ns))
        finally:
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            if self._opening is not None:  # a bus being opened in a thread: let it finish, close() stops it
                await asyncio.wait([self._opening], timeout=10.0)
            if self.links:
                await asyncio.wait([asyncio.ensure_future(link.stop()) for link in self.links.values()],
                                   timeout=LINKS_STOP_S)
            status = await asyncio.to_thread(self.tap.close)
        return status

    async def _can(self) -> None:
        while True:
            self._opening = asyncio.ensure_future(asyncio.to_thread(self.tap.open_bus_reader))
            try:
                await asyncio.shield(self._opening)
            except CanDriverError as exc:
                if self.can_error != str(exc):
                    log.error("%s; recording without CAN, retrying every %g s", exc, CAN_RETRY_S)
                self.can_error = str(exc)
                await self.clock.sleep(CAN_RETRY_S)
                continue
            self.can_error = None
            self._can_open = True
            return

    def _on_scan(self, received: ReceivedScan[Any]) -> None:
        self.scans[received.sensor] += 1

    def _on_state(self, change: StateChange) -> None:
        self.states[change.sensor] = change.state

    def line(self, started_ns: int) -> str:
        """One progress line: time, size, messages, each link's state and scans, CAN."""
        status = self.tap.status()
        elapsed = (self.clock.monotonic_ns() - started_ns) / NS_PER_S
        links = ", ".join(f"{name} {self.states.get(name, LinkState.CONNECTING).value} {self.scans[name]} scans"
                          for name in self.links)
        can = "CAN reading" if self._can_open else f"CAN: {self.can_error or 'opening'}"
        return (f"{elapsed:7.1f} s  {status.bytes_written / 1e6:7.2f} MB  {status.messages} messages "
                f"({status.durable_messages} on disk)  {links}  {can}"
                + (f"  dropped {status.dropped}" if status.dropped else ""))
