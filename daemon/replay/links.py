"""A lidar client fed from a drive log instead of a socket: the same codec, the same start-up exchange.

    link = RecordedLink(client, clock, timers)     # client: what `client_for` makes, on the replay's clock
    link.receive(chunk)                            # each recorded read, in time order, the clock at its time
    ...                                            # timers: the link's deadlines (start-up timeouts, sleeps)

The daemon's link (`drivers.sick.link.SensorLink`) runs a session per TCP connection: `reset()`, the
start-up exchange (`configure`), then `feed()` of every read. Here the same steps run on the recorded reads:
a new connection number is a new session; its start-up exchange, where it was recorded, runs the client's
own `configure` against the recorded replies (what the client sends goes nowhere; each `receive` gets the
next recorded read of the connection at its recorded time, or a `LinkTimeout` at the deadline the client
set, as on the socket), so whatever the start-up learnt (the LD-MRS's beam tilt and upside-down mode, the
scans it dropped while configuring, the device clock it set) is learnt again. A connection whose recording
begins with scans (bag imports, captures started mid-stream) has no start-up to run: it is streamed
straight away. The silence watchdog's STALE is reported where the recorded stream fell silent.

The start-up coroutine is driven by hand, without an event loop: everything it awaits is a `Wait` from the
replay connection or the link's clock, which the replay resolves in time order with everything else.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Callable, Coroutine, Generator
from typing import Any

from daemon.core.clock import ManualClock, seconds_to_ns
from daemon.recording.format import LidarChunk
from drivers.sick.decode_stream import detect_protocol
from drivers.sick.errors import LinkClosed, LinkTimeout, SickError
from drivers.sick.ldmrs.framing import DATA_TYPE_REPLY, DATA_TYPE_SCAN, LdmrsFramer
from drivers.sick.link import Connection, LinkState, SensorLink
from drivers.sick.lms.framing import make_framer

log = logging.getLogger(__name__)

Schedule = Callable[[int, Callable[[], None]], None]
"""`schedule(at_ns, callback)`: call `callback` when the replay's clock reaches `at_ns`."""


class Wait:
    """What a replayed start-up waits for: the next read of its connection (`read`) or only time, until
    `deadline_ns`. The replay sends the read's bytes in, or None when the deadline came first."""

    __slots__ = ("deadline_ns", "read")

    def __init__(self, deadline_ns: int, read: bool) -> None:
        self.deadline_ns = deadline_ns
        self.read = read

    def __await__(self) -> Generator[Wait, bytes | None, bytes | None]:
        return (yield self)


class LinkClock:
    """The replay's clock as a link sees it: its sleeps are `Wait`s the replay resolves."""

    def __init__(self, clock: ManualClock) -> None:
        self.clock = clock

    def monotonic_ns(self) -> int:
        return self.clock.monotonic_ns()

    def wall_ns(self) -> int:
        return self.clock.wall_ns()

    async def sleep(self, seconds: float) -> None:
        await Wait(self.clock.monotonic_ns() + max(0, seconds_to_ns(seconds)), read=False)


class _Writer:
    """What the client writes goes nowhere (the device's answers are recorded); counted."""

    def __init__(self) -> None:
        self.bytes = 0

    def write(self, data: bytes) -> None:
        self.bytes += len(data)

    async def drain(self) -> None:
        return None


class ReplayConnection(Connection):
    """A `Connection` whose reads are the recorded reads of one TCP connection."""

    def __init__(self, clock: LinkClock, name: str) -> None:
        super().__init__(None, _Writer(), clock, name)  # type: ignore[arg-type]  # no socket: reads are Waits

    async def receive(self, timeout_s: float, what: str = "device reply") -> tuple[bytes, int]:
        data = await Wait(self.clock.monotonic_ns() + seconds_to_ns(timeout_s), read=True)
        if data is None:
            raise LinkTimeout(f"{what}: no answer within {timeout_s:g} s")
        if not data:
            raise LinkClosed("the device closed the connection")
        return data, self.clock.monotonic_ns()


class _Startup:
    """A start-up coroutine stepped by hand: `wait` is what it waits for, `done`/`error` how it ended."""

    def __init__(self, coroutine: Coroutine[Any, Any, None]) -> None:
        self.coroutine = coroutine
        self.wait: Wait | None = None
        self.done = False
        self.error: BaseException | None = None
        self.step(None)

    def step(self, value: bytes | None) -> None:
        try:
            awaited = self.coroutine.send(value)
        except StopIteration:
            self.done, self.wait = True, None
            return
        except (SickError, OSError) as exc:  # what fails a session on the socket too
            self.done, self.wait, self.error = True, None, exc
            return
        if not isinstance(awaited, Wait):
            self.coroutine.close()
            raise RuntimeError(f"a replayed start-up awaited {awaited!r}: only reads and clock sleeps replay")
        self.wait = awaited

    def abandon(self) -> None:
        if not self.done:
            self.coroutine.close()
            self.done, self.wait = True, None


class RecordedLink:
    """One sensor's recorded stream into its client, session by session."""

    def __init__(self, client: SensorLink[Any], clock: ManualClock, schedule: Schedule, *,
                 has_startup: Callable[[int], bool]) -> None:
        self.client = client
        self.clock = clock
        self.schedule = schedule
        self.has_startup = has_startup
        """Whether a connection's recording holds its start-up exchange (see `startup_recorded`)."""
        self.link_clock = LinkClock(clock)
        self.connection: int | None = None
        self.startup: _Startup | None = None
        self.streaming = False
        self._reads: deque[bytes] = deque()
        self._last_scan_seen = 0
        self._stale_check_at: int | None = None
        self.sessions = 0
        self.failed_startups: list[str] = []

    # ------------------------------------------------------------------------------------------ input
    def receive(self, chunk: LidarChunk) -> None:
        """One recorded read, at the clock's current time (its receive time)."""
        if chunk.connection != self.connection:
            self._new_session(chunk.connection)
        if self.streaming:
            self.client.feed(chunk.data, self.clock.monotonic_ns())
            self._watch()
            return
        startup = self.startup
        if startup is None or startup.done:
            return  # the start-up failed: the socket was closed, these bytes were never read
        self._reads.append(chunk.data)
        self._serve_reads()

    def finish(self) -> None:
        """The log ended: the link stops."""
        if self.startup is not None:
            self.startup.abandon()
        self.client.report_state(LinkState.STOPPED, "stopped")

    # --------------------------------------------------------------------------------------- sessions
    def _new_session(self, connection: int) -> None:
        if self.startup is not None:
            self.startup.abandon()
        self.connection = connection
        self.sessions += 1
        self.streaming = False
        self._reads.clear()
        client = self.client
        client.report_state(LinkState.CONNECTING, f"{client.host}:{client.port}")
        client.report_state(LinkState.CONFIGURING, "start-up exchange")
        client.reset()
        if not self.has_startup(connection):
            self.startup = None
            self._configured()
            return
        self.startup = _Startup(client.configure(ReplayConnection(self.link_clock, client.name)))
        self._after_step()

    def _serve_reads(self) -> None:
        startup = self.startup
        while startup is not None and not startup.done and startup.wait is not None and startup.wait.read \
                and self._reads:
            startup.step(self._reads.popleft())
            self._after_step()

    def _after_step(self) -> None:
        startup = self.startup
        assert startup is not None
        if startup.done:
            if startup.error is None:
                self._configured()
                for data in list(self._reads):  # read with the last reply: streamed now
                    self.client.feed(data, self.clock.monotonic_ns())
                self._reads.clear()
            else:
                reason = str(startup.error) or type(startup.error).__name__
                self.failed_startups.append(reason)
                self.client.report_state(LinkState.ERROR, reason)
            return
        wait = startup.wait
        assert wait is not None
        if wait.read and self._reads:
            self._serve_reads()
            return
        token = startup, wait
        self.schedule(wait.deadline_ns, lambda: self._deadline(token))

    def _deadline(self, token: tuple[_Startup, Wait]) -> None:
        startup, wait = token
        if startup is not self.startup or startup.done or startup.wait is not wait:
            return  # answered (or abandoned) before its deadline
        startup.step(None)
        self._after_step()

    def _configured(self) -> None:
        client = self.client
        client.connects += 1
        self.streaming = True
        self._last_scan_seen = client.scans
        client.feed(b"", self.clock.monotonic_ns())
        self._watch()

    # --------------------------------------------------------------------------------------- silence
    def _watch(self) -> None:
        """Schedule the silence check (one pending at a time, moved on lazily)."""
        if self._stale_check_at is None:
            self._stale_check_at = self.clock.monotonic_ns() + seconds_to_ns(self.client.silence_timeout_s)
            self.schedule(self._stale_check_at, self._check_silence)

    def _check_silence(self) -> None:
        self._stale_check_at = None
        if not self.streaming:
            return
        client = self.client
        if client.scans != self._last_scan_seen:
            self._last_scan_seen = client.scans
            self._watch()
            return
        timeout = client.silence_timeout_s
        client.report_state(LinkState.STALE, f"no scan for more than {timeout:g} s (limit {timeout:g} s)")
        client.report_state(LinkState.CONNECTING, f"{client.host}:{client.port}")
        self.streaming = False  # what still arrives on this connection was never read: the socket is gone


def startup_recorded(protocol: str | None, head: bytes) -> bool | None:
    """Whether a connection's first bytes hold the start-up exchange: True at a reply, False at scans first,
    None while undecided (more bytes needed).

    An LMS1xx answers every request (`sAN`, `sRA`, `sWA`, `sEA`, `sFA`) before it streams `sSN`; an LD-MRS
    streams scans to every client from the moment it connects, so a reply (0x2020) before its second scan
    is a recorded start-up."""
    protocol = protocol or detect_protocol(head)
    if protocol == "ldmrs":
        framer = LdmrsFramer()
        framer.feed(head)
        scans = 0
        while True:
            try:
                frame = framer.next_frame()
            except SickError:
                continue
            if frame is None:
                return None
            if frame.data_type == DATA_TYPE_REPLY:
                return True
            if frame.data_type == DATA_TYPE_SCAN:
                scans += 1
                if scans >= 2:
                    return False
    if protocol in ("cola-a", "cola-b"):
        cola = make_framer(protocol)  # type: ignore[arg-type]  # checked just above
        cola.feed(head)
        while True:
            try:
                telegram = cola.next_frame()
            except SickError:
                continue
            if telegram is None:
                return None
            command = bytes(telegram.payload[:3])
            if command in (b"sAN", b"sRA", b"sWA", b"sEA", b"sFA", b"sMA"):
                return True
            if command == b"sSN":
                return False
    return None
