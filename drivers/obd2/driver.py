"""The CAN driver: one guarded bus, one notifier (`LoopNotifier`: on the event loop where the bus has a
descriptor), the broadcast decoder, the OBD-II client and the vehicle state. This is what the daemon and
`atlascar2 can-dump` run.

    async with CanDriver(config.can, config.vehicle, config.freshness) as driver:
        state = driver.state()          # VehicleState, freshness applied now
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import can
from can.typechecking import CanFilter
from cantools.database.can import Database

from daemon.core.clock import Clock, SystemClock, ns_to_seconds
from daemon.core.config.schema import Can, Freshness, Vehicle
from drivers.obd2.broadcast import BroadcastDecoder, BroadcastHealth
from drivers.obd2.bus import guard_bus, open_bus, receive_filters
from drivers.obd2.client import ObdClient, ObdStatus, resolve_pids
from drivers.obd2.dbc import load_dbc
from drivers.obd2.errors import FrameError
from drivers.obd2.guard import GuardedBus
from drivers.obd2.notifier import LoopNotifier
from drivers.obd2.state import VehicleState, VehicleStateTracker

log = logging.getLogger(__name__)


class BroadcastListener(can.Listener):
    """Notifier callback: stamp each frame on arrival, decode it, update the tracker. Bad frames are counted
    (and logged now and then), never raised into the notifier. `on_frame(msg, recv_ns)` sees every frame
    first, with the stamp the decoder gets (a recorder's tap)."""

    def __init__(self, decoder: BroadcastDecoder, tracker: VehicleStateTracker, clock: Clock,
                 on_frame: Callable[[can.Message, int], None] | None = None) -> None:
        self.decoder = decoder
        self.tracker = tracker
        self.clock = clock
        self.on_frame = on_frame
        self.bad_frames = 0
        self.last_error: str | None = None

    def on_message_received(self, msg: can.Message) -> None:
        recv_ns = self.clock.monotonic_ns()
        if self.on_frame is not None:
            self.on_frame(msg, recv_ns)
        try:  # the checks and counts of `feed_message`, without building a sample per frame
            signals = self.decoder.message_signals(msg)
        except FrameError as exc:
            self.bad_frames += 1
            self.last_error = str(exc)
            if self.bad_frames in (1, 10, 100) or self.bad_frames % 1000 == 0:
                log.warning("broadcast frame error (%d so far): %s", self.bad_frames, exc)
            return
        if signals is not None:
            self.tracker.on_signals(msg.arbitration_id, signals, recv_ns)

    def on_error(self, exc: Exception) -> None:
        self.last_error = f"bus error: {exc}"
        log.error("CAN bus error: %s", exc)


@dataclass(frozen=True)
class DriverStatus:
    broadcast: BroadcastHealth
    obd: ObdStatus
    sent: dict[str, int]
    refused: dict[str, int]
    bad_frames: int
    last_error: str | None


class CanDriver:
    """Vehicle state from the car's CAN bus. `bus` may be any python-can bus (tests pass a `virtual` one);
    by default it is opened from `config`. The driver always talks through a `GuardedBus`. `on_frame(msg,
    recv_ns)` is called with every frame received (through the kernel filters), before it is decoded."""

    def __init__(self, config: Can, vehicle: Vehicle, freshness: Freshness, *, clock: Clock | None = None,
                 bus: can.BusABC | None = None, db: Database | None = None,
                 dbc_path: str | Path | None = None,
                 on_frame: Callable[[can.Message, int], None] | None = None) -> None:
        self.config = config
        self.clock = clock or SystemClock()
        self.db = db if db is not None else load_dbc(dbc_path if dbc_path is not None else config.dbc)
        resolve_pids(config.obd.pids)  # an unknown PID name fails here, not in the background
        self.decoder = BroadcastDecoder(self.db)
        self.tracker = VehicleStateTracker(vehicle, freshness)
        self._given_bus = bus
        self.bus: GuardedBus | None = None
        self.notifier: LoopNotifier | None = None
        self.obd: ObdClient | None = None
        self._listener = BroadcastListener(self.decoder, self.tracker, self.clock, on_frame)
        self._obd_task: asyncio.Task[None] | None = None

    @property
    def uses_obd(self) -> bool:
        return self.config.obd.enabled and not self.config.listen_only

    def filters(self) -> list[CanFilter]:
        return receive_filters(self.decoder.frame_ids, obd=self.uses_obd)

    async def start(self) -> None:
        raw = self._given_bus if self._given_bus is not None else open_bus(self.config, self.filters())
        if self._given_bus is not None:
            raw.set_filters(self.filters())
        self.bus = guard_bus(raw, self.config, now=lambda: ns_to_seconds(self.clock.monotonic_ns()))
        loop = asyncio.get_running_loop()
        try:
            self.notifier = LoopNotifier(self.bus, [self._listener], timeout=0.1, loop=loop)
        except Exception:
            await self.stop()
            raise
        self.obd = ObdClient(self.bus, self.notifier, self.config.obd, self.clock,
                             listen_only=self.config.listen_only, on_speed=self.tracker.on_obd_speed)
        self.tracker.obd_status = self.obd.status.state.value
        if self.uses_obd:
            self.obd.attach()
            self._obd_task = asyncio.create_task(self._run_obd(), name="obd2-client")

    async def _run_obd(self) -> None:
        assert self.obd is not None
        try:
            await self.obd.run()
        except asyncio.CancelledError:
            raise
        except Exception:  # the broadcast path must survive any OBD-II bug
            log.exception("OBD-II client stopped")

    def state(self) -> VehicleState:
        if self.obd is not None:
            self.tracker.obd_status = self.obd.status.state.value
        return self.tracker.snapshot(self.clock.monotonic_ns())

    def status(self) -> DriverStatus:
        """A copy of every counter now (later changes do not show in it)."""
        obd = replace(self.obd.status, supported=dict(self.obd.status.supported)) if self.obd else ObdStatus()
        health = self.decoder.health
        broadcast = replace(health, frames=health.frames.copy(), length_errors=health.length_errors.copy(),
                            decode_errors=health.decode_errors.copy())
        sent = dict(self.bus.sent) if self.bus else {}
        refused = dict(self.bus.refused) if self.bus else {}
        return DriverStatus(broadcast, obd, sent, refused, self._listener.bad_frames, self._listener.last_error)

    async def stop(self) -> None:
        if self._obd_task is not None:
            self._obd_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._obd_task
            self._obd_task = None
        if self.obd is not None:
            self.obd.close()
        if self.notifier is not None:
            self.notifier.stop(timeout=1.0)
            self.notifier = None
        if self.bus is not None:
            if self._given_bus is None:
                self.bus.shutdown()
            else:
                self.bus.release()
            self.bus = None

    async def __aenter__(self) -> CanDriver:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()
