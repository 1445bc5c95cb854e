"""The socketcand server against python-can's own `socketcand` client, in this process, on loopback.

The server runs in its own thread and loop (`ServerThread`), since python-can's client blocks its caller; the
other end of the served `virtual` channel stands for the emulator. Frames both ways, several clients, a slow
client, the connect handshake while the bus is busy, refusals and shutdown.
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import can
import pytest

from calibration import machine_slowdown
from drivers.obd2.errors import SocketcandError
from drivers.obd2.socketcand.messages import Echo, ErrorText, Hi, server_decoder
from drivers.obd2.socketcand.probe import check_server
from drivers.obd2.socketcand.server import check_bind_address, parse_endpoint
from drivers.obd2.socketcand.thread import ServerThread

WAIT_S = 5.0 * machine_slowdown()


@contextmanager
def served(channel: str, **options: object) -> Iterator[tuple[ServerThread, can.BusABC]]:
    """A server for `channel` on a free loopback port, and the channel's other end (the car)."""
    served_bus = can.Bus(interface="virtual", channel=channel)
    car = can.Bus(interface="virtual", channel=channel)
    try:
        with ServerThread(served_bus, channel, port=0, **options) as server:  # type: ignore[arg-type]
            yield server, car
    finally:
        served_bus.shutdown()
        car.shutdown()


@contextmanager
def client(server: ServerThread, channel: str) -> Iterator[can.BusABC]:
    bus = can.Bus(interface="socketcand", host="127.0.0.1", port=server.port, channel=channel)
    try:
        yield bus
    finally:
        bus.shutdown()


def recv_all(bus: can.BusABC, n: int) -> list[can.Message]:
    out: list[can.Message] = []
    deadline = time.monotonic() + WAIT_S
    while len(out) < n and time.monotonic() < deadline:
        msg = bus.recv(0.1)
        if msg is not None:
            out.append(msg)
    return out


@contextmanager
def raw_client(port: int, channel: str, *, receive_buffer: int | None = None) -> Iterator[socket.socket]:
    """A hand-made client that does the handshake and then does what the test says (or nothing at all)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    if receive_buffer:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer)
    sock.settimeout(WAIT_S)
    try:
        sock.connect(("127.0.0.1", port))
        assert sock.recv(64) == b"< hi >"
        sock.sendall(f"< open {channel} >".encode())
        assert sock.recv(64) == b"< ok >"
        sock.sendall(b"< rawmode >")
        assert sock.recv(64) == b"< ok >"
        yield sock
    finally:
        sock.close()


def read_messages(sock: socket.socket, n: int) -> list[object]:
    decoder = server_decoder()
    out: list[object] = []
    while len(out) < n:
        decoder.feed(sock.recv(256))
        out.extend(decoder.messages_and_errors())
    return out


def wait_for(condition: Callable[[], bool], what: str) -> None:
    deadline = time.monotonic() + WAIT_S
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.01)


FRAMES = [can.Message(arbitration_id=0x236, data=bytes.fromhex("1011000000100045"), is_extended_id=False),
          can.Message(arbitration_id=0x418, data=bytes.fromhex("44000000000000"), is_extended_id=False),
          can.Message(arbitration_id=0x123, data=b"", is_extended_id=False),
          can.Message(arbitration_id=0x18DAF110, data=b"\x02\x01", is_extended_id=True)]


def _same(a: can.Message, b: can.Message) -> bool:
    return (a.arbitration_id, bytes(a.data), a.is_extended_id) == (b.arbitration_id, bytes(b.data), b.is_extended_id)


def test_python_cans_client_reads_the_bus_and_sends_onto_it(new_channel: Callable[[], str]) -> None:
    channel = new_channel()
    with served(channel, handshake_quiet_s=0.0) as (server, car), client(server, channel) as bus:
        before = time.time()
        for msg in FRAMES:
            car.send(msg)
        got = recv_all(bus, len(FRAMES))
        assert len(got) == len(FRAMES) and all(_same(a, b) for a, b in zip(got, FRAMES, strict=True))
        # the timestamp is the server's receive time (wall clock, microseconds), as socketcand's
        assert all(before - 1e-3 <= m.timestamp <= time.time() for m in got)
        request = can.Message(arbitration_id=0x7DF, data=bytes.fromhex("02010D0000000000"), is_extended_id=False)
        bus.send(request)
        heard = car.recv(WAIT_S)
        assert heard is not None and _same(heard, request)
        status = server.status()
    assert status.bus_frames == len(FRAMES) and status.client_frames == 1 and status.dropped == 0
    (one,) = status.clients
    assert (one.state, one.sent, one.transmitted, one.rejected) == ("raw", len(FRAMES), 1, 0)


def test_every_client_gets_every_frame_and_the_others_sends_but_never_its_own(new_channel: Callable[[], str]) -> None:
    channel = new_channel()
    with served(channel, handshake_quiet_s=0.0) as (server, car), \
            client(server, channel) as first, client(server, channel) as second:
        for msg in FRAMES:
            car.send(msg)
        assert all(len(recv_all(bus, len(FRAMES))) == len(FRAMES) for bus in (first, second))
        first.send(can.Message(arbitration_id=0x7E0, data=bytes.fromhex("3000000000000000"), is_extended_id=False))
        heard = recv_all(second, 1)
        assert len(heard) == 1 and heard[0].arbitration_id == 0x7E0  # as SocketCAN loops it back to other sockets
        assert car.recv(WAIT_S) is not None
        assert first.recv(0.3) is None  # not to the sender
        assert len(server.status().clients) == 2


def test_a_slow_client_loses_frames_alone_and_holds_up_nothing(new_channel: Callable[[], str]) -> None:
    """One client never reads. Its kernel buffers and backlog are small here so that they fill quickly; the
    reading client gets every frame, and the bus is read as fast as it is written."""
    channel = new_channel()
    n = 3000
    with served(channel, handshake_quiet_s=0.0, client_backlog_bytes=8192, send_buffer_bytes=4096) as (server, car), \
            raw_client(server.port, channel, receive_buffer=4096), client(server, channel) as reader:
        received: list[can.Message] = []
        done = threading.Event()

        def read() -> None:
            while len(received) < n and not done.is_set():
                msg = reader.recv(0.1)
                if msg is not None:
                    received.append(msg)

        thread = threading.Thread(target=read, name="test-socketcand-reader")
        thread.start()
        try:
            for i in range(n):  # about 2,000 frames/s, above the car's whole bus
                car.send(can.Message(arbitration_id=0x215, data=i.to_bytes(8, "big"), is_extended_id=False))
                if i % 20 == 19:
                    time.sleep(0.01)
            thread.join(WAIT_S + n / 1000)
        finally:
            done.set()
            thread.join()
        status = server.status()
    assert [int.from_bytes(m.data, "big") for m in received] == list(range(n))
    slow, fast = sorted(status.clients, key=lambda c: c.sent)
    assert fast.dropped == 0 and fast.sent == n
    assert slow.dropped > 0 and slow.sent + slow.dropped == n and status.dropped == slow.dropped
    assert status.bus_frames == n


@contextmanager
def busy_bus(car: can.BusABC) -> Iterator[None]:
    """The car sends about 5,000 frames/s meanwhile."""
    stop = threading.Event()

    def flood() -> None:
        while not stop.is_set():
            for _ in range(10):
                car.send(can.Message(arbitration_id=0x236, data=bytes(8), is_extended_id=False))
            time.sleep(0.002)

    flooder = threading.Thread(target=flood, name="test-socketcand-flood")
    flooder.start()
    try:
        yield
    finally:
        stop.set()
        flooder.join()


def _late_first_read(port: int, channel: str) -> bytes:
    """The handshake as python-can makes it, by a client that reads the `< ok >` of rawmode 0.1 s late (as a
    python-can descheduled on a busy machine does: 46 of 60 connects failed so, against a server in another
    process while this one ran three busy threads, before the quiet interval)."""
    with socket.create_connection(("127.0.0.1", port), timeout=WAIT_S) as sock:
        assert sock.recv(64) == b"< hi >"
        sock.sendall(f"< open {channel} >".encode())
        assert sock.recv(64) == b"< ok >"
        sock.sendall(b"< rawmode >")
        time.sleep(0.1)
        return sock.recv(256)


@pytest.mark.parametrize("quiet_s", [0.0, 0.5])
def test_a_client_that_reads_late_finds_only_ok_after_rawmode(new_channel: Callable[[], str], quiet_s: float) -> None:
    """python-can takes its whole first read after `< rawmode >` for the `< ok >`: a frame read with it fails the
    connect ("Expected '< ok >' got ..."). Without the quiet interval that is what a late reader finds."""
    channel = new_channel()
    with served(channel, handshake_quiet_s=quiet_s) as (server, car), busy_bus(car):
        first = _late_first_read(server.port, channel)
    if quiet_s:
        assert first == b"< ok >"
    else:
        assert first.startswith(b"< ok >< frame 236 ")


def test_a_client_that_speaks_ends_its_quiet_interval_at_once(new_channel: Callable[[], str]) -> None:
    """python-can has read the `< ok >` before it sends anything, so its first `send` (or an echo) proves it."""
    channel = new_channel()
    with served(channel, handshake_quiet_s=60.0) as (server, car), raw_client(server.port, channel) as sock:
        car.send(FRAMES[0])
        wait_for(lambda: server.status().clients[0].quiet_skipped == 1, "a frame held back")
        sock.sendall(b"< echo >")
        assert read_messages(sock, 1) == [Echo()]
        car.send(FRAMES[1])
        (frame,) = read_messages(sock, 1)
        assert frame.frame.can_id == 0x418  # type: ignore[attr-defined]


def test_python_can_connects_while_the_bus_is_busy(new_channel: Callable[[], str]) -> None:
    channel = new_channel()
    with served(channel) as (server, car), busy_bus(car):
        for _ in range(4):
            with client(server, channel) as bus:
                assert len(recv_all(bus, 5)) == 5
        assert server.status().connections == 4


def test_a_bus_that_is_not_served_fails_python_cans_connect_in_words(new_channel: Callable[[], str]) -> None:
    channel = new_channel()
    with served(channel) as (server, _), pytest.raises(can.CanError, match="could not open bus"):
        can.Bus(interface="socketcand", host="127.0.0.1", port=server.port, channel="can0")


def test_garbage_from_a_client_is_counted_and_its_connection_goes_on(new_channel: Callable[[], str]) -> None:
    channel = new_channel()
    with served(channel) as (server, car), raw_client(server.port, channel) as sock:
        sock.sendall(b"\x00\xffnoise< send 7DF 9 >< send 7DF 8 2 1 d 0 0 0 0 0 >")
        heard = car.recv(WAIT_S)
        assert heard is not None and bytes(heard.data) == bytes.fromhex("02010D0000000000")
        sock.sendall(b"< frobnicate >< echo >")
        assert read_messages(sock, 2) == [ErrorText("unknown command"), Echo()]
        wait_for(lambda: server.status().rejected == 2, "two rejected elements")


def test_clients_beyond_the_limit_are_told_and_closed(new_channel: Callable[[], str]) -> None:
    channel = new_channel()
    with served(channel, max_clients=1) as (server, _), raw_client(server.port, channel):
        with socket.create_connection(("127.0.0.1", server.port), timeout=WAIT_S) as extra:
            assert extra.recv(64) == b"< error too many clients >"
            assert extra.recv(64) == b""
        assert server.status().connections == 2


def test_stopping_closes_every_connection(new_channel: Callable[[], str]) -> None:
    channel = new_channel()
    with served(channel) as (server, _), raw_client(server.port, channel) as sock:
        server.stop()
        assert sock.recv(64) == b""
        with pytest.raises(OSError):
            socket.create_connection(("127.0.0.1", server.port), timeout=WAIT_S).close()


def test_only_loopback_is_served_unless_asked_for_with_a_warning(caplog: pytest.LogCaptureFixture) -> None:
    for host in ("127.0.0.1", "127.0.0.53", "::1", "localhost"):
        check_bind_address(host)
    for host in ("0.0.0.0", "", "192.168.1.10", "::", "car.local"):
        with pytest.raises(SocketcandError, match="only loopback"):
            check_bind_address(host)
    with caplog.at_level(logging.WARNING):
        check_bind_address("192.168.1.10", allow_non_loopback=True)
    assert "NOT a loopback address" in caplog.text


def test_a_server_on_a_non_loopback_address_does_not_start() -> None:
    bus = can.Bus(interface="virtual", channel="socketcand-refused")
    try:
        with pytest.raises(SocketcandError, match="only loopback"):
            ServerThread(bus, "x", host="0.0.0.0", port=0).start()
    finally:
        bus.shutdown()


def test_endpoints() -> None:
    assert parse_endpoint("127.0.0.1:29536") == ("127.0.0.1", 29536)
    assert parse_endpoint("[::1]:0") == ("::1", 0)
    for bad in ("127.0.0.1", ":29536", "127.0.0.1:http", "127.0.0.1:70000"):
        with pytest.raises(ValueError, match="HOST:PORT"):
            parse_endpoint(bad)


# ------------------------------------------------------------------------- checking a server before python-can
def test_the_check_passes_a_socketcand_server(new_channel: Callable[[], str]) -> None:
    channel = new_channel()
    with served(channel) as (server, _):
        check_server("127.0.0.1", server.port)
        wait_for(lambda: server.status().clients == (), "the check's connection to end")


def test_the_check_says_when_nothing_listens() -> None:
    with socket.socket() as placeholder:
        placeholder.bind(("127.0.0.1", 0))
        port = placeholder.getsockname()[1]
    with pytest.raises(SocketcandError, match=r"no socketcand server at 127\.0\.0\.1"):
        check_server("127.0.0.1", port, timeout_s=WAIT_S)


@contextmanager
def fake_server(greeting: bytes | None) -> Iterator[int]:
    """A listener that greets with `greeting` (None: says nothing) and holds the connection open."""
    listener = socket.create_server(("127.0.0.1", 0))
    done = threading.Event()

    def serve() -> None:
        conn, _ = listener.accept()
        with conn:
            if greeting is not None:
                conn.sendall(greeting)
            done.wait(WAIT_S)

    thread = threading.Thread(target=serve, name="test-fake-socketcand")
    thread.start()
    try:
        yield listener.getsockname()[1]
    finally:
        done.set()
        thread.join()
        listener.close()


@pytest.mark.parametrize(("greeting", "match"), [
    (None, "sent no socketcand greeting within 0.3 s"),
    (b"SSH-2.0-OpenSSH_9.6\r\n", "does not speak socketcand"),
    (b"< ok >", "greeted with Ok"),
])
def test_the_check_says_what_is_wrong_with_another_listener(greeting: bytes | None, match: str) -> None:
    with fake_server(greeting) as port, pytest.raises(SocketcandError, match=match):
        check_server("127.0.0.1", port, timeout_s=0.3)


def test_the_codec_reads_the_greeting_a_probe_expects() -> None:
    decoder = server_decoder()
    decoder.feed(b"< h")
    assert decoder.next_message() is None
    decoder.feed(b"i >")
    assert decoder.next_message() == Hi()


# --------------------------------------------------------------------------------- the emulator's command line
@pytest.mark.parametrize(("endpoint", "fragment"), [
    ("0.0.0.0:29536", "loopback addresses only"),
    ("192.168.1.10:29536", "loopback addresses only"),
    ("127.0.0.1", "is not HOST:PORT"),
])
def test_the_emulator_serves_loopback_only(endpoint: str, fragment: str, capsys: pytest.CaptureFixture[str]) -> None:
    from drivers.obd2.emulator.__main__ import build_parser
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--serve-socketcand", endpoint])
    assert fragment in capsys.readouterr().err


def test_the_emulator_says_when_its_port_is_taken() -> None:
    import subprocess
    import sys
    with socket.create_server(("127.0.0.1", 0)) as taken:
        port = taken.getsockname()[1]
        done = subprocess.run([sys.executable, "-m", "drivers.obd2.emulator", "--serve-socketcand",
                               f"127.0.0.1:{port}", "--duration", "5"], capture_output=True, text=True,
                              timeout=60 * machine_slowdown())
    assert done.returncode == 2 and f"cannot serve socketcand on 127.0.0.1:{port}" in done.stderr, done.stderr
    assert "emulator ready" not in done.stdout
