"""The shared SensorLink base on a ManualClock: stale detection, backoff, timeouts, consumer faults."""

from __future__ import annotations

import asyncio
import contextlib
import socket
from collections.abc import Awaitable, Callable

import pytest

from daemon.core.clock import ManualClock, SystemClock
from drivers.sick.errors import DeviceError, LinkTimeout, SettingRefused
from drivers.sick.link import Connection, LinkState, ReceivedScan, SensorLink, StateChange, race_clock

pytestmark = pytest.mark.timeout(30)


class LineLink(SensorLink[bytes]):
    """A toy protocol: every newline-terminated line is a 'scan'; `fail` makes the start-up exchange fail."""

    fail: str = ""

    def reset(self) -> None:
        self.pending = b""

    async def configure(self, conn: Connection) -> None:
        if self.fail:
            raise DeviceError(self.fail)

    def feed(self, data: bytes, recv_ns: int) -> None:
        self.pending += data
        while b"\n" in self.pending:
            line, self.pending = self.pending.split(b"\n", 1)
            self.deliver(line, recv_ns, recv_ns - 1000, 1.5)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def test_half_open_socket_is_stale_after_the_silence_timeout(wait_until: Callable[..., Awaitable[float]]) -> None:
    writers: list[asyncio.StreamWriter] = []

    async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        writers.append(writer)
        writer.write(b"one\n")
        await asyncio.sleep(30)  # then silence, socket open: what a half-open link looks like

    server = await asyncio.start_server(serve, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    clock = ManualClock()
    states: list[StateChange] = []
    scans: list[ReceivedScan[bytes]] = []
    link = LineLink("127.0.0.1", port, clock=clock, on_state=states.append, on_scan=scans.append,
                    silence_timeout_s=0.5)
    link.start()
    try:
        await wait_until(lambda: link.state is LinkState.STREAMING, 5.0, "streaming")
        assert scans[0].scan == b"one" and scans[0].sweep_ns == scans[0].recv_ns - 1000
        clock.advance(0.4)
        await asyncio.sleep(0.05)
        assert link.state is LinkState.STREAMING  # 0.4 s of silence is within the limit
        for _ in range(4):
            clock.advance(0.05)
            await asyncio.sleep(0.01)
        await wait_until(lambda: any(s.state is LinkState.STALE for s in states), 5.0, "stale")
        stale = next(s for s in states if s.state is LinkState.STALE)
        assert "no scan" in stale.reason and stale.at_ns >= 500_000_000
    finally:
        await link.stop()
        server.close()
    assert link.state is LinkState.STOPPED


async def test_refused_connections_back_off_exponentially_capped_at_one_second(
        wait_until: Callable[..., Awaitable[float]]) -> None:
    clock = ManualClock()
    states: list[StateChange] = []
    link = LineLink("127.0.0.1", free_port(), clock=clock, on_state=states.append)
    link.start()
    delays = []
    try:
        for attempt in range(1, 8):
            await wait_until(lambda n=attempt: sum(s.state is LinkState.ERROR for s in states) >= n, 5.0,
                             f"failure {attempt}")
            await wait_until(lambda: clock.next_deadline_ns() is not None, 5.0, "the backoff sleep")
            deadline = clock.next_deadline_ns()
            assert deadline is not None
            delays.append(round((deadline - clock.monotonic_ns()) / 1e9, 6))
            clock.set(deadline)
    finally:
        await link.stop()
    assert delays == [0.05, 0.1, 0.2, 0.4, 0.8, 1.0, 1.0]
    assert all("connection refused" in s.reason for s in states if s.state is LinkState.ERROR)


async def test_failed_start_up_is_an_error_with_the_reason(wait_until: Callable[..., Awaitable[float]]) -> None:
    writers: list[asyncio.StreamWriter] = []
    server = await asyncio.start_server(lambda r, w: writers.append(w), "127.0.0.1", 0)
    link = LineLink("127.0.0.1", server.sockets[0].getsockname()[1], clock=SystemClock())
    link.fail = "log in: refused"
    states: list[StateChange] = []
    link.on_state = states.append
    link.start()
    try:
        await wait_until(lambda: any(s.state is LinkState.ERROR for s in states), 5.0, "error")
    finally:
        await link.stop()
        server.close()
        for writer in writers:
            writer.transport.abort()
    assert [s.state for s in states[:3]] == [LinkState.CONNECTING, LinkState.CONFIGURING, LinkState.ERROR]
    assert states[2].reason == "log in: refused"


async def test_a_raising_consumer_does_not_stop_the_link(wait_until: Callable[..., Awaitable[float]]) -> None:
    writers: list[asyncio.StreamWriter] = []

    async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        writers.append(writer)
        for i in range(5):
            writer.write(b"scan %d\n" % i)
            await writer.drain()
            await asyncio.sleep(0.01)
        await reader.read()  # until the client closes
        writer.transport.abort()

    server = await asyncio.start_server(serve, "127.0.0.1", 0)
    seen: list[bytes] = []

    def consumer(scan: ReceivedScan[bytes]) -> None:
        seen.append(scan.scan)
        raise RuntimeError("consumer bug")

    link = LineLink("127.0.0.1", server.sockets[0].getsockname()[1], on_scan=consumer, silence_timeout_s=5.0)
    link.start()
    try:
        await wait_until(lambda: len(seen) == 5, 5.0, "all scans")
        assert link.state is LinkState.STREAMING and link.connects == 1
    finally:
        await link.stop()
        server.close()
        for writer in writers:
            writer.transport.abort()


async def test_non_fatal_device_error_is_reported_and_streaming_goes_on() -> None:
    link = LineLink("127.0.0.1", 1, clock=SystemClock())
    states: list[StateChange] = []
    link.on_state = states.append
    link.state = LinkState.STREAMING
    link.device_error("sFA 5: invalid data")
    assert [(s.state, s.reason) for s in states] == [(LinkState.ERROR, "sFA 5: invalid data"),
                                                     (LinkState.STREAMING, "streaming continues")]
    assert link.state is LinkState.STREAMING and link.last_device_error == "sFA 5: invalid data"


async def test_race_clock_times_out_on_the_clock_given() -> None:
    clock = ManualClock()
    never: asyncio.Future[None] = asyncio.get_running_loop().create_future()
    task = asyncio.ensure_future(race_clock(clock, never, 2.0, "a reply"))
    await asyncio.sleep(0.01)
    assert not task.done()
    clock.advance(2.0)
    with pytest.raises(LinkTimeout, match="a reply: no answer within 2 s"):
        await task
    assert never.cancelled()
    assert await race_clock(clock, asyncio.sleep(0, result=7), 1.0, "x") == 7


async def test_connect_timeout_on_the_clock(wait_until: Callable[..., Awaitable[float]]) -> None:
    """A listener whose accept queue is full never completes the handshake: the connect must time out."""
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(0)
    port = listener.getsockname()[1]
    fillers = []
    for _ in range(4):
        s = socket.socket()
        s.setblocking(False)
        with contextlib.suppress(BlockingIOError):
            s.connect(("127.0.0.1", port))
        fillers.append(s)
    clock = ManualClock()
    states: list[StateChange] = []
    link = LineLink("127.0.0.1", port, clock=clock, on_state=states.append, connect_timeout_s=2.0)
    link.start()
    try:
        await wait_until(lambda: clock.next_deadline_ns() is not None, 5.0, "the connect timer")
        await asyncio.sleep(0.2)
        if any(s.state is LinkState.CONFIGURING for s in states):
            pytest.skip("this kernel completed the handshake despite the full accept queue")
        clock.advance(2.0)
        await wait_until(lambda: any(s.state is LinkState.ERROR for s in states), 5.0, "the timeout")
    finally:
        await link.stop()
        listener.close()
        for s in fillers:
            s.close()
    error = next(s for s in states if s.state is LinkState.ERROR)
    assert "no answer within 2 s" in error.reason and error.at_ns == 2_000_000_000


async def test_receive_by_names_the_whole_request_timeout(wait_until: Callable[..., Awaitable[float]]) -> None:
    clock = ManualClock()
    conn = Connection(asyncio.StreamReader(), None, clock)  # type: ignore[arg-type]  # receive only reads
    deadline = clock.monotonic_ns() + 1_000_000_000
    clock.advance(0.96)
    task = asyncio.ensure_future(conn.receive_by(deadline, 1.0, "read status"))
    await wait_until(lambda: clock.next_deadline_ns() is not None, 5.0, "the read timer")
    clock.advance(0.04)
    with pytest.raises(LinkTimeout, match=r"^read status: no reply within 1 s$"):
        await task
    with pytest.raises(LinkTimeout, match=r"^read status: no reply within 1 s$"):
        await conn.receive_by(deadline, 1.0, "read status")  # already past the deadline


def test_constructor_calls_the_warm_up_hook() -> None:
    class Warmed(LineLink):
        warmed = 0

        def warm_up(self) -> None:
            Warmed.warmed += 1

    Warmed("127.0.0.1", 1)
    assert Warmed.warmed == 1


class RefusingLink(LineLink):
    """A device that refuses a setting on every start-up, until `refuse` is cleared."""

    refuse = True

    async def configure(self, conn: Connection) -> None:
        if self.refuse:
            raise SettingRefused("ignore near range (0x110A)", "off", "the device refused")


async def test_a_setting_refusal_backs_off_longer_then_recovers(wait_until: Callable[..., Awaitable[float]]) -> None:
    writers: list[asyncio.StreamWriter] = []

    async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        writers.append(writer)
        writer.write(b"scan\n")
        await reader.read()  # until the client closes
        writer.transport.abort()

    server = await asyncio.start_server(serve, "127.0.0.1", 0)
    clock = ManualClock()
    states: list[StateChange] = []
    link = RefusingLink("127.0.0.1", server.sockets[0].getsockname()[1], clock=clock, on_state=states.append,
                        silence_timeout_s=100.0)
    link.start()
    waits = []
    try:
        for attempt in range(1, 6):
            await wait_until(lambda n=attempt: sum("next attempt in" in s.reason for s in states) >= n, 5.0,
                             f"refusal {attempt}")
            assert link.next_attempt_ns is not None and link.health().refusal is not None
            waits.append((link.next_attempt_ns - clock.monotonic_ns()) / 1e9)
            clock.set(link.next_attempt_ns)
        link.refuse = False
        await wait_until(lambda: link.state is LinkState.STREAMING, 5.0, "streaming once the device accepts")
        assert link.refusal is None and link.health().refusal is None
    finally:
        await link.stop()
        server.close()
        for writer in writers:
            writer.transport.abort()
        await server.wait_closed()
    assert waits == [5.0, 10.0, 20.0, 40.0, 60.0]
    refused = [s.reason for s in states if s.state is LinkState.ERROR]
    assert refused[1] == "ignore near range (0x110A): cannot set off: the device refused; next attempt in 5 s"
