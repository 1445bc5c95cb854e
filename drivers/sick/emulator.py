"""The asyncio TCP emulator both SICK devices use: a server, per-connection sessions, streaming, faults.

A device emulator subclasses `DeviceEmulator` and provides a `Session` per connection:

    class MySession(Session):
        def receive(self, data: bytes) -> list[bytes]:   # bytes from the client -> replies to write
            ...
        def next_stream_telegram(self) -> bytes | None:  # called every `period_s` while `streaming`
            ...

    class MyEmulator(DeviceEmulator):
        period_s = 0.08                                   # the device's scan period
        def new_session(self) -> MySession: ...

    emu = MyEmulator()                 # binds 127.0.0.1 (never another address by default)
    port = await emu.start()           # port=0 picks a free port; returns the bound one
    emu.stall(1.0)                     # fault injection, callable at any time (see below)
    await emu.stop()

Faults (apply to every open connection unless said otherwise):
- `drop_connections()`: abort every client socket now (the client sees a reset / EOF);
- `refuse_for(s)`: also stop listening for `s` seconds (connects are refused), then listen again on the same
  port; `restart()` is the same with an immediate return;
- `stall(s)`: send nothing (no replies, no scans) for `s` seconds while keeping the socket open, as a hung
  device or a half-open link does; telegrams due meanwhile are dropped, not queued;
- `send_garbage(data)`: write these bytes now, between two telegrams;
- `truncate_next(n=1)`: cut each of the next `n` telegrams to half its length;
- `set_delay(s)`: wait `s` seconds before writing each telegram (0 = off).

Streaming runs every `period_s`, or, with a `pacer` (replay: each recorded scan at its recorded time), when
the pacer says the next telegram is due. All timing goes through the `Clock`.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
from collections.abc import Callable

from daemon.core.clock import Clock, SystemClock, seconds_to_ns

log = logging.getLogger(__name__)

PACED_RETRY_S = 0.01
"""With a pacer, how soon the stream asks again when nothing was sent (no scan due yet, not subscribed)."""


class Session:
    """The protocol state of one client connection. Subclasses implement `receive` and streaming."""

    streaming: bool = False
    """True while the client is subscribed to scans: `next_stream_telegram` is then called every period."""
    due_ns: int = 0
    """Scheduled time (the emulator clock's monotonic ns) of the telegram `next_stream_telegram` is asked for:
    stamp device time from it, not from the moment of sending, so the device clock stays regular whatever
    the event loop's jitter (as a real device's does)."""

    def receive(self, data: bytes) -> list[bytes]:
        """Bytes from the client; returns the replies to write, in order."""
        return []

    def next_stream_telegram(self) -> bytes | None:
        """The next streamed telegram (framed), or None to send nothing this period."""
        return None


class _Client:
    def __init__(self, session: Session, writer: asyncio.StreamWriter) -> None:
        self.session = session
        self.writer = writer
        self.tasks: list[asyncio.Task[None]] = []


class DeviceEmulator:
    """TCP server base: accepts clients, runs one Session each, streams every `period_s`, injects faults."""

    period_s: float = 0.02
    name: str = "emulator"

    def __init__(self, host: str = "127.0.0.1", port: int = 0, *, clock: Clock | None = None) -> None:
        self.host = host
        self.requested_port = port
        self.clock: Clock = clock or SystemClock()
        self.port = 0
        self._server: asyncio.base_events.Server | None = None
        self._clients: set[_Client] = set()
        self._stall_until_ns = 0
        self._truncate = 0
        self._delay_s = 0.0
        self._refuse_task: asyncio.Task[None] | None = None
        self.telegrams_sent = 0
        self.connections = 0
        self.last_request_ns: int | None = None
        """When a client last sent anything (the emulator clock's monotonic ns): a client that has been quiet
        for a while after subscribing has finished its start-up exchange."""
        self.pacer: Callable[[int], int | None] | None = None
        """Streaming on a schedule instead of every `period_s`: called with the previous telegram's due time
        (the emulator clock's monotonic ns), returns the next one's, or None when nothing is scheduled yet."""

    # ---------------------------------------------------------------------------------- subclass hooks
    def new_session(self) -> Session:
        raise NotImplementedError

    # --------------------------------------------------------------------------------------- lifecycle
    async def start(self) -> int:
        """Listen; returns the bound port (the one asked for, or a free one for port 0)."""
        self._server = await asyncio.start_server(self._on_client, self.host, self.port or self.requested_port,
                                                  reuse_address=True)
        self.port = self._server.sockets[0].getsockname()[1]
        log.info("%s listening on %s:%d", self.name, self.host, self.port)
        return self.port

    async def stop(self) -> None:
        if self._refuse_task is not None:
            self._refuse_task.cancel()
        await self._close_server()
        self.drop_connections()
        await asyncio.sleep(0)

    async def __aenter__(self) -> DeviceEmulator:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    @property
    def client_count(self) -> int:
        return len(self._clients)

    @property
    def streaming_clients(self) -> int:
        """Clients subscribed to the stream now."""
        return sum(1 for client in self._clients if client.session.streaming)

    # ------------------------------------------------------------------------------------------ faults
    def drop_connections(self) -> None:
        for client in list(self._clients):
            for task in client.tasks:
                task.cancel()
            client.writer.transport.abort()
        self._clients.clear()

    def refuse_for(self, seconds: float) -> asyncio.Task[None]:
        """Drop every connection and refuse new ones for `seconds`, then listen on the same port again."""
        self.drop_connections()

        async def cycle() -> None:
            await self._close_server()
            await self.clock.sleep(seconds)
            await self.start()

        self._refuse_task = asyncio.get_running_loop().create_task(cycle())
        return self._refuse_task

    def stall(self, seconds: float) -> None:
        self._stall_until_ns = self.clock.monotonic_ns() + seconds_to_ns(seconds)

    def send_garbage(self, data: bytes | None = None, size: int = 64) -> None:
        garbage = data if data is not None else os.urandom(size)
        for client in list(self._clients):
            client.writer.write(garbage)

    def truncate_next(self, count: int = 1) -> None:
        self._truncate += count

    def set_delay(self, seconds: float) -> None:
        self._delay_s = max(0.0, seconds)

    @property
    def stalled(self) -> bool:
        return self.clock.monotonic_ns() < self._stall_until_ns

    # ---------------------------------------------------------------------------------------- internals
    async def _close_server(self) -> None:
        server, self._server = self._server, None
        if server is not None:
            server.close()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(server.wait_closed(), 0.5)

    async def _on_client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        client = _Client(self.new_session(), writer)
        self._clients.add(client)
        self.connections += 1
        loop = asyncio.get_running_loop()
        client.tasks = [loop.create_task(self._read_loop(client, reader)),
                        loop.create_task(self._stream_loop(client))]
        try:
            await asyncio.gather(*client.tasks)
        except (asyncio.CancelledError, ConnectionError, OSError):
            pass
        finally:
            for task in client.tasks:
                task.cancel()
            self._clients.discard(client)
            writer.transport.abort()

    async def _read_loop(self, client: _Client, reader: asyncio.StreamReader) -> None:
        while True:
            data = await reader.read(65536)
            if not data:
                for task in client.tasks:
                    if task is not asyncio.current_task():
                        task.cancel()
                return
            self.last_request_ns = self.clock.monotonic_ns()
            for reply in client.session.receive(data):
                await self._send(client, reply)

    async def _stream_loop(self, client: _Client) -> None:
        next_ns = self.clock.monotonic_ns()
        while True:
            now = self.clock.monotonic_ns()
            if self.pacer is not None:
                due = self.pacer(next_ns)
                if due is None:
                    await self.clock.sleep(PACED_RETRY_S)
                    continue
                next_ns = due
            else:
                period_ns = seconds_to_ns(self.period_s)  # the device's rate may be reconfigured
                next_ns += period_ns
                if next_ns < now - period_ns:  # fell far behind (a stall or a slow consumer): do not burst
                    next_ns = now + period_ns
            await self.clock.sleep((next_ns - now) / 1e9)
            telegram = None
            if client.session.streaming:
                client.session.due_ns = next_ns
                telegram = client.session.next_stream_telegram()
                if telegram is not None:
                    await self._send(client, telegram)
            if telegram is None and self.pacer is not None:  # the due scan was not taken: do not spin on it
                await self.clock.sleep(PACED_RETRY_S)

    async def _send(self, client: _Client, telegram: bytes) -> None:
        if self.stalled:
            return
        if self._delay_s > 0:
            await self.clock.sleep(self._delay_s)
        if self._truncate > 0:
            self._truncate -= 1
            telegram = telegram[:max(1, len(telegram) // 2)]
        client.writer.write(telegram)
        self.telegrams_sent += 1
        await client.writer.drain()
