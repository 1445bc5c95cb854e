"""The asyncio TCP link both SICK drivers build on: connect, configure, stream, detect silence, reconnect.

A driver subclasses `SensorLink` and fills in three hooks; the base owns the socket, the timing and the
state machine, and never parses a byte itself (the codecs are sans-IO):

    class MyClient(SensorLink[MyScan]):
        def warm_up(self) -> None:                         # called by the constructor: compile numba kernels
            my_codec.warm_up()
        def reset(self) -> None:                           # a new connection: fresh framer/codec state
            self.framer = MyFramer()
        async def configure(self, conn: Connection) -> None:   # the start-up exchange
            await conn.send(request_bytes)
            data, recv_ns = await conn.receive(timeout_s=1.0)  # raises LinkTimeout
            ...                                               # raise a SickError to fail
        def feed(self, data: bytes, recv_ns: int) -> None:  # streaming bytes
            for scan in decode(data):
                self.deliver(scan, recv_ns, sweep_ns=...)     # -> on_scan(ReceivedScan)

    client = MyClient("127.0.0.1", 2112, clock=SystemClock(), on_scan=print, on_state=print)
    # on_bytes=f(data, recv_ns, connection): every chunk read, start-up included, e.g. for a recorder
    task = client.start()          # or: await client.run()
    ...
    await client.stop()

States (reported to `on_state(StateChange)` with the monotonic time of the change):
CONNECTING -> CONFIGURING -> STREAMING (first scan delivered) -> STALE (no scan for `silence_timeout_s`:
the socket may be half-open) -> CONNECTING ...; ERROR(reason) after a refused connection, a connect timeout,
a failed start-up exchange or a device error, then CONNECTING again after the backoff; STOPPED after `stop()`.
The backoff doubles from `backoff_initial_s` to at most `backoff_max_s` (1 s) and starts over once a
connection has streamed. A start-up that fails with `SettingRefused` (the device refuses a setting the planner
relies on, or reads back another value: retrying at once will not change that) waits longer: from
`refusal_backoff_initial_s` (5 s) doubling to `refusal_backoff_max_s` (60 s), and the ERROR reason says so
(`...; next attempt in 5 s`), so a misconfigured device is neither hammered nor given up on.

What the start-up learnt about the device is kept for health reports: `identity` (a `DeviceIdentity`),
`settings` (one `SettingCheck` per setting), and `health()` returns both with the state as a `LinkHealth`.
`inspect(apply=False)` visits the device once outside the reconnect loop (the `atlascar2 sensors` command).

All timing goes through the `Clock` (timeouts, the silence watchdog, backoff, stamps).
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import logging
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

from daemon.core.clock import Clock, Stamped, SystemClock, seconds_to_ns
from drivers.sick.errors import LinkClosed, LinkTimeout, SettingRefused, SickError
from drivers.sick.health import DeviceIdentity, DeviceReport, SettingCheck

log = logging.getLogger(__name__)

ScanT = TypeVar("ScanT")
R = TypeVar("R")

READ_SIZE = 65536


class LinkState(enum.Enum):
    CONNECTING = "connecting"
    CONFIGURING = "configuring"
    STREAMING = "streaming"
    STALE = "stale"
    ERROR = "error"
    STOPPED = "stopped"


@dataclass(frozen=True, slots=True)
class StateChange:
    """One state transition of a link."""

    sensor: str
    state: LinkState
    reason: str
    """Why (always set for ERROR and STALE; e.g. 'connection refused', 'sFA 2: unknown method index')."""
    at_ns: int
    """Monotonic time of the change (the link's clock)."""


@dataclass(frozen=True, slots=True)
class LinkHealth:
    """A link's health as a plain record: its state and what the last start-up learnt about the device."""

    sensor: str
    state: LinkState
    reason: str
    since_ns: int
    """Monotonic time of the last state change."""
    identity: DeviceIdentity | None
    settings: tuple[SettingCheck, ...]
    connects: int
    scans: int
    device_errors: int
    last_device_error: str
    refusal: str | None
    """The setting refusal that keeps the link from streaming (None when there is none)."""
    next_attempt_ns: int | None
    """When the link tries again after a failure (monotonic; None while connected or stopped)."""

    def to_dict(self) -> dict[str, object]:
        return {"sensor": self.sensor, "state": self.state.value, "reason": self.reason, "since_ns": self.since_ns,
                "identity": None if self.identity is None else self.identity.to_dict(),
                "settings": [s.to_dict() for s in self.settings], "connects": self.connects, "scans": self.scans,
                "device_errors": self.device_errors, "last_device_error": self.last_device_error,
                "refusal": self.refusal, "next_attempt_ns": self.next_attempt_ns}


@dataclass(frozen=True, slots=True)
class ReceivedScan(Generic[ScanT]):
    """A scan as delivered to `on_scan`: the decoded scan and its times on the host's monotonic clock."""

    sensor: str
    scan: ScanT
    recv_ns: int
    """When the bytes that completed this scan were read from the socket."""
    sweep_ns: int
    """When the device measured it (device time mapped to host time); `recv_ns` when no mapping exists."""
    device_time_s: float | None = None
    """The device's own time stamp of the scan (unwrapped), if it has one."""

    def stamped(self) -> Stamped[ScanT]:
        """The scan as a `Stamped` value with its receive time, for freshness checks."""
        return Stamped(self.scan, self.recv_ns)

    def age_s(self, clock: Clock) -> float:
        """Seconds since the scan's bytes were received."""
        return (clock.monotonic_ns() - self.recv_ns) / 1e9


async def race_clock(clock: Clock, awaitable: Awaitable[R], timeout_s: float, what: str) -> R:
    """Await `awaitable`, or raise LinkTimeout after `timeout_s` of `clock` time."""
    task = asyncio.ensure_future(awaitable)
    if task.done():
        return task.result()
    timer = asyncio.ensure_future(clock.sleep(timeout_s))
    try:
        done, _ = await asyncio.wait({task, timer}, return_when=asyncio.FIRST_COMPLETED)
    except BaseException:
        task.cancel()
        timer.cancel()
        raise
    if task in done:
        timer.cancel()
        return task.result()
    task.cancel()
    with contextlib.suppress(BaseException):
        await task
    raise LinkTimeout(f"{what}: no answer within {timeout_s:g} s")


class Connection:
    """One TCP connection as the start-up exchange sees it."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, clock: Clock,
                 name: str = "sick", on_bytes: Callable[[bytes, int], None] | None = None) -> None:
        self.reader = reader
        self.writer = writer
        self.clock = clock
        self.name = name
        self.on_bytes = on_bytes

    async def send(self, data: bytes) -> None:
        self.writer.write(data)
        await self.writer.drain()

    async def receive(self, timeout_s: float, what: str = "device reply") -> tuple[bytes, int]:
        """The next chunk of bytes and its receive time (monotonic ns); LinkTimeout, LinkClosed."""
        data = await race_clock(self.clock, self.reader.read(READ_SIZE), timeout_s, what)
        if not data:
            raise LinkClosed("the device closed the connection")
        recv_ns = self.clock.monotonic_ns()
        if self.on_bytes is not None:
            self.on_bytes(data, recv_ns)
        return data, recv_ns

    async def receive_by(self, deadline_ns: int, request_timeout_s: float, what: str) -> tuple[bytes, int]:
        """The next chunk before `deadline_ns` (monotonic) of a request allowed `request_timeout_s` in all.

        For a request answered over several reads: the LinkTimeout names the request's own timeout, not the
        few milliseconds that were left when the last read began.
        """
        remaining_s = (deadline_ns - self.clock.monotonic_ns()) / 1e9
        try:
            if remaining_s <= 0:
                raise LinkTimeout(what)
            return await self.receive(remaining_s, what)
        except LinkTimeout:
            raise LinkTimeout(f"{what}: no reply within {request_timeout_s:g} s") from None


    async def request(self, request: bytes, take_reply: Callable[[], R | None],
                      on_data: Callable[[bytes, int], None], timeout_s: float, what: str,
                      resend_s: float | None = None) -> R:
        """Send `request`; return the first reply `take_reply()` finds once `on_data` has been fed the bytes.

        `take_reply` looks through what the driver's codec has decoded so far (None: not there yet). With
        `resend_s` the request is sent again every `resend_s` until a reply comes, within `timeout_s` in all:
        after a stall the link reconnects while the device may still be hung, and the first request should be
        answered as soon as it recovers, not a whole timeout later. Only for requests that are safe to repeat
        (a late duplicate reply reaches the driver like any unsolicited message). LinkTimeout, LinkClosed.
        """
        await self.send(request)
        now = self.clock.monotonic_ns()
        deadline = now + seconds_to_ns(timeout_s)
        period_ns = None if resend_s is None else seconds_to_ns(resend_s)
        resend_at = deadline if period_ns is None else now + period_ns
        while True:
            reply = take_reply()
            if reply is not None:
                return reply
            now = self.clock.monotonic_ns()
            if period_ns is not None and resend_at <= now < deadline:
                log.debug("%s: %s: no reply yet, asking again", self.name, what)
                await self.send(request)
                resend_at = now + period_ns
            try:
                data, recv_ns = await self.receive_by(min(deadline, resend_at), timeout_s, what)
            except LinkTimeout:
                if self.clock.monotonic_ns() >= deadline:
                    raise
                continue  # time to ask again
            on_data(data, recv_ns)


class SensorLink(Generic[ScanT]):
    """Reconnecting TCP client base. Subclasses implement `reset`, `configure` and `feed`, and `warm_up` if their
    decoder has numba kernels (see module doc)."""

    def __init__(self, host: str, port: int, *, name: str = "sick", clock: Clock | None = None,
                 on_scan: Callable[[ReceivedScan[ScanT]], None] | None = None,
                 on_state: Callable[[StateChange], None] | None = None,
                 connect_timeout_s: float = 2.0, silence_timeout_s: float = 0.5,
                 backoff_initial_s: float = 0.05, backoff_max_s: float = 1.0,
                 refusal_backoff_initial_s: float = 5.0, refusal_backoff_max_s: float = 60.0,
                 on_bytes: Callable[[bytes, int, int], None] | None = None) -> None:
        if min(connect_timeout_s, silence_timeout_s, backoff_initial_s, backoff_max_s, refusal_backoff_initial_s,
               refusal_backoff_max_s) <= 0:
            raise ValueError("timeouts and backoff times must be positive")
        self.host = host
        self.port = port
        self.name = name
        self.clock: Clock = clock or SystemClock()
        self.on_scan = on_scan
        self.on_state = on_state
        self.on_bytes = on_bytes
        """Every chunk read from the device, start-up exchange included: (bytes, recv_ns, connection number),
        with the receive stamp the link itself uses; for recording the raw stream."""
        self.sessions = 0
        """TCP connections opened so far (the connection number `on_bytes` gives is the count before this one)."""
        self.connect_timeout_s = connect_timeout_s
        self.silence_timeout_s = silence_timeout_s
        self.backoff_initial_s = backoff_initial_s
        self.backoff_max_s = backoff_max_s
        self.refusal_backoff_initial_s = refusal_backoff_initial_s
        self.refusal_backoff_max_s = refusal_backoff_max_s
        self.state = LinkState.STOPPED
        self.state_since_ns = self.clock.monotonic_ns()
        self.reason = ""
        self.connects = 0
        """Connections that completed the start-up exchange."""
        self.scans = 0
        self.device_errors = 0
        self.last_device_error = ""
        self.identity: DeviceIdentity | None = None
        """What the device reported about itself on the last start-up (filled by the subclass)."""
        self.settings: tuple[SettingCheck, ...] = ()
        """Every setting the last start-up checked, in order (filled by the subclass)."""
        self.refusal: SettingRefused | None = None
        self.next_attempt_ns: int | None = None
        self._stopping = False
        self._task: asyncio.Task[None] | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._last_scan_ns = 0
        self._session_scans = 0
        self._drop: tuple[LinkState, str] | None = None  # why this side ended the connection
        self.warm_up()

    # ----------------------------------------------------------------------------------- subclass hooks
    def warm_up(self) -> None:
        """Compile (or load from the cache) the decoder's numba kernels; the constructor calls it.

        Without it a cold cache compiles on the first scan, on the event loop: that scan takes a second or more,
        every other link on the loop stalls meanwhile and may be declared stale. Drivers with kernels override
        this with their module's once-per-process `warm_up()`.
        """

    def reset(self) -> None:
        """A new connection starts: drop all codec state of the previous one."""

    async def configure(self, conn: Connection) -> None:
        """The start-up exchange. Return when the device will stream; raise to fail this connection."""

    def feed(self, data: bytes, recv_ns: int) -> None:
        """Bytes read while streaming; call `deliver()` for every complete scan."""
        raise NotImplementedError

    async def shutdown(self, conn: Connection) -> None:
        """Called on `stop()` while connected, before closing (e.g. cancel the scan subscription)."""

    async def visit(self, conn: Connection, apply: bool) -> None:
        """`inspect()`'s exchange: fill `identity` and `settings`; write the settings only if `apply`.

        Must not start or stop the device's measurement unless applying (the device may serve other clients).
        """
        raise NotImplementedError

    # ------------------------------------------------------------------------------------ for subclasses
    def deliver(self, scan: ScanT, recv_ns: int, sweep_ns: int | None = None,
                device_time_s: float | None = None) -> None:
        """Hand one scan to the consumer; the first one after a (re)connect makes the link STREAMING."""
        self.scans += 1
        self._session_scans += 1
        self._last_scan_ns = self.clock.monotonic_ns()
        if self.state is not LinkState.STREAMING:
            self._set_state(LinkState.STREAMING, "scans arriving")
        if self.on_scan is not None:
            try:
                self.on_scan(ReceivedScan(self.name, scan, recv_ns, recv_ns if sweep_ns is None else sweep_ns,
                                          device_time_s))
            except Exception:  # a consumer's bug must not take the sensor link down
                log.exception("%s: on_scan consumer raised", self.name)

    def device_error(self, reason: str, fatal: bool = False) -> None:
        """A device error while streaming (an `sFA`, an LD-MRS error message): never swallowed.

        Logged, counted, kept in `last_device_error`, and reported to `on_state` as an ERROR change with the
        reason followed by the current state again ("streaming continues"): `state` itself stays. With
        `fatal`, the connection is dropped instead and the link reconnects (state ERROR with the reason).
        """
        self.device_errors += 1
        self.last_device_error = reason
        log.warning("%s: device error: %s", self.name, reason)
        if fatal:
            self._drop = (LinkState.ERROR, reason)
            self._abort()
        else:
            self._notify(StateChange(self.name, LinkState.ERROR, reason, self.clock.monotonic_ns()))
            self._notify(StateChange(self.name, self.state, "streaming continues", self.clock.monotonic_ns()))

    def report_state(self, state: LinkState, reason: str) -> None:
        """Set and report a state as `run()`'s session does, for code that runs a session's steps itself (fast
        replay of a drive log: `reset`, `configure`, `feed` on recorded bytes)."""
        self._set_state(state, reason)

    # --------------------------------------------------------------------------------------- reporting
    def health(self) -> LinkHealth:
        """The link's state with the device's identity and settings from the last start-up."""
        refusal = None if self.refusal is None else str(self.refusal)
        return LinkHealth(self.name, self.state, self.reason, self.state_since_ns, self.identity, self.settings,
                          self.connects, self.scans, self.device_errors, self.last_device_error, refusal,
                          self.next_attempt_ns)

    async def inspect(self, apply: bool = False) -> DeviceReport:
        """Connect once, read the device's identity and settings (write them too if `apply`), disconnect.

        Never raises for the device's sake: a refused connection, a timeout or a refusal is the report's `error`.
        """
        self.identity = None
        self.settings = ()
        try:
            reader, writer = await race_clock(
                self.clock, asyncio.open_connection(self.host, self.port), self.connect_timeout_s,
                f"connect to {self.host}:{self.port}")
        except (OSError, LinkTimeout) as exc:
            return DeviceReport(self.name, error=f"connect to {self.host}:{self.port} failed: {_describe(exc)}")
        error = None
        try:
            self.reset()
            await self.visit(Connection(reader, writer, self.clock, self.name), apply)
        except (SickError, OSError) as exc:
            error = _describe(exc)
        finally:
            writer.transport.abort()
        return DeviceReport(self.name, self.identity, self.settings, error, apply)

    # ------------------------------------------------------------------------------------------- running
    def start(self) -> asyncio.Task[None]:
        """Run in the background on the current event loop."""
        if self._task is None or self._task.done():
            self._task = asyncio.get_running_loop().create_task(self.run(), name=f"sick-link-{self.name}")
        return self._task

    async def stop(self) -> None:
        """Stop streaming, close the connection and end `run()`; the state becomes STOPPED."""
        self._stopping = True
        task = self._task
        if task is not None and not task.done() and task is not asyncio.current_task():
            task.cancel()  # the session sends its shutdown telegrams, then closes
            with contextlib.suppress(asyncio.CancelledError):
                await task
        else:
            self._abort()  # a run() awaited directly: its read sees the connection close
        self._set_state(LinkState.STOPPED, "stopped")

    async def run(self) -> None:
        """Connect, configure and stream until `stop()`, reconnecting with capped exponential backoff."""
        self._stopping = False
        delay = self.backoff_initial_s
        refusal_delay = self.refusal_backoff_initial_s
        try:
            while not self._stopping:
                self.next_attempt_ns = None
                if await self._session():
                    delay = self.backoff_initial_s  # a connection that streamed: start the backoff over
                    refusal_delay = self.refusal_backoff_initial_s
                if self._stopping:
                    break
                if self.refusal is not None:  # retrying soon cannot help: wait longer, and say so
                    wait = refusal_delay
                    refusal_delay = min(self.refusal_backoff_max_s, refusal_delay * 2)
                    self._set_state(LinkState.ERROR, f"{self.reason}; next attempt in {wait:g} s")
                else:
                    wait = delay
                    delay = min(self.backoff_max_s, delay * 2)
                self.next_attempt_ns = self.clock.monotonic_ns() + seconds_to_ns(wait)
                await self.clock.sleep(wait)
        finally:
            self.next_attempt_ns = None
            self._abort()
            if self.state is not LinkState.STOPPED:
                self._set_state(LinkState.STOPPED, "stopped")

    async def _session(self) -> bool:
        """One connection from connect to loss. Returns True if it streamed scans."""
        self.refusal = None
        self._set_state(LinkState.CONNECTING, f"{self.host}:{self.port}")
        try:
            reader, writer = await race_clock(
                self.clock, asyncio.open_connection(self.host, self.port), self.connect_timeout_s,
                f"connect to {self.host}:{self.port}")
        except (OSError, LinkTimeout) as exc:
            self._set_state(LinkState.ERROR, f"connect to {self.host}:{self.port} failed: {_describe(exc)}")
            return False
        self._writer = writer
        self._drop = None
        self._session_scans = 0
        connection = self.sessions
        self.sessions += 1
        tap = self.on_bytes
        conn = Connection(reader, writer, self.clock, self.name,
                          None if tap is None else lambda data, recv_ns: tap(data, recv_ns, connection))
        watchdog: asyncio.Task[None] | None = None
        try:
            self._set_state(LinkState.CONFIGURING, "start-up exchange")
            self.reset()
            await self.configure(conn)
            self.connects += 1
            self._last_scan_ns = self.clock.monotonic_ns()
            watchdog = asyncio.get_running_loop().create_task(self._watchdog())
            self.feed(b"", self.clock.monotonic_ns())  # bytes that arrived with the last reply
            while data := await reader.read(READ_SIZE):
                recv_ns = self.clock.monotonic_ns()
                if tap is not None:
                    tap(data, recv_ns, connection)
                self.feed(data, recv_ns)
            if self._drop is not None:
                self._set_state(*self._drop)
            elif not self._stopping:
                self._set_state(LinkState.ERROR, "the device closed the connection")
        except asyncio.CancelledError:
            if self._stopping:
                with contextlib.suppress(Exception):
                    await race_clock(self.clock, self.shutdown(conn), 0.5, "shutdown")
            raise
        except (SickError, OSError) as exc:
            # DeviceError, LinkTimeout, LinkClosed, codec errors from the start-up exchange; socket errors.
            if isinstance(exc, SettingRefused) and self._drop is None:
                self.refusal = exc
            self._set_state(*(self._drop or (LinkState.ERROR, _describe(exc))))
        finally:
            if watchdog is not None:
                watchdog.cancel()
            self._abort()
        return self._session_scans > 0

    async def _watchdog(self) -> None:
        """Declare the link stale when no scan arrived for `silence_timeout_s` (catches half-open sockets)."""
        limit_ns = seconds_to_ns(self.silence_timeout_s)
        period = min(0.05, self.silence_timeout_s / 4)
        while True:
            await self.clock.sleep(period)
            silent_ns = self.clock.monotonic_ns() - self._last_scan_ns
            if silent_ns > limit_ns:
                self._drop = (LinkState.STALE,
                              f"no scan for {silent_ns / 1e9:.2f} s (limit {self.silence_timeout_s:g} s)")
                self._abort()
                return

    def _abort(self) -> None:
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.transport.abort()

    def _set_state(self, state: LinkState, reason: str) -> None:
        if state is self.state and reason == self.reason:
            return
        self.state = state
        self.reason = reason
        self.state_since_ns = self.clock.monotonic_ns()
        level = logging.WARNING if state in (LinkState.ERROR, LinkState.STALE) else logging.INFO
        log.log(level, "%s: %s (%s)", self.name, state.value, reason)
        self._notify(StateChange(self.name, state, reason, self.clock.monotonic_ns()))

    def _notify(self, change: StateChange) -> None:
        if self.on_state is not None:
            try:
                self.on_state(change)
            except Exception:
                log.exception("%s: on_state consumer raised", self.name)


def _describe(exc: BaseException) -> str:
    if isinstance(exc, ConnectionRefusedError):
        return "connection refused"
    text = str(exc) or type(exc).__name__
    return text
