"""`LoopNotifier` with the socketcand client: the bus is read on the event loop (no reader thread), every
frame that arrived is delivered (filtered frames in the same read hold none back), and a server that goes away
is reported once to the listeners and stops the reading (no loop spinning on a closed socket).

The server runs in its own thread (`ServerThread`) on a `virtual` channel whose other end stands for the car.
"""

from __future__ import annotations

import asyncio
import threading
import time

import can
import pytest

from calibration import machine_slowdown
from drivers.obd2.notifier import LoopNotifier
from drivers.obd2.socketcand.client import SocketcandBus
from drivers.obd2.socketcand.thread import ServerThread

WAIT_S = 10.0 * machine_slowdown()


class Collect(can.Listener):
    def __init__(self) -> None:
        self.frames: list[int] = []
        self.threads: set[str] = set()
        self.errors: list[Exception] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.frames.append(msg.arbitration_id)
        self.threads.add(threading.current_thread().name)

    def on_error(self, exc: Exception) -> None:
        self.errors.append(exc)


async def _until(condition: object, what: str) -> None:
    deadline = time.monotonic() + WAIT_S
    while not condition():  # type: ignore[operator]
        assert time.monotonic() < deadline, what
        await asyncio.sleep(0.01)


async def test_every_frame_of_a_burst_arrives_on_the_loop_thread_and_a_closed_server_is_reported_once() -> None:
    channel = f"loop-notifier-{id(object())}"
    served = can.Bus(interface="virtual", channel=channel)
    car = can.Bus(interface="virtual", channel=channel)
    server = ServerThread(served, channel, "127.0.0.1", 0).start()
    bus = None
    notifier = None
    try:
        bus = SocketcandBus(channel, "127.0.0.1", server.port,
                            can_filters=[{"can_id": 0x200, "can_mask": 0x7FF, "extended": False}])
        listener = Collect()
        threads_before = threading.active_count()
        notifier = LoopNotifier(bus, [listener], timeout=0.1, loop=asyncio.get_running_loop())
        assert threading.active_count() == threads_before  # read on the loop: no reader thread
        await asyncio.sleep(0.2)  # the server has subscribed the client to the bus
        for i in range(200):  # one burst: many frames per TCP read; every other one filtered out
            car.send(can.Message(arbitration_id=0x200 if i % 2 == 0 else 0x300, data=[i % 256] * 8,
                                 is_extended_id=False))
        await _until(lambda: len(listener.frames) >= 100, f"100 frames, got {len(listener.frames)}")
        await asyncio.sleep(0.2)
        assert listener.frames == [0x200] * 100
        assert listener.threads == {threading.current_thread().name}
        assert listener.errors == []
        server.stop()
        await _until(lambda: listener.errors, "the closed connection reported")
        await asyncio.sleep(0.3)  # were the reader still registered, the closed socket would report again
        assert len(listener.errors) == 1 and isinstance(listener.errors[0], can.CanOperationError)
        assert notifier.exception is listener.errors[0]
    finally:
        if notifier is not None:
            notifier.stop()
        if bus is not None:
            bus.shutdown()
        server.stop()
        served.shutdown()
        car.shutdown()


@pytest.mark.parametrize("filtered_last", [True, False])
def test_recv_zero_gives_every_buffered_match_even_behind_filtered_frames(filtered_last: bool) -> None:
    channel = f"loop-notifier-buffer-{filtered_last}"
    served = can.Bus(interface="virtual", channel=channel)
    car = can.Bus(interface="virtual", channel=channel)
    try:
        with ServerThread(served, channel, "127.0.0.1", 0) as server:
            bus = SocketcandBus(channel, "127.0.0.1", server.port,
                                can_filters=[{"can_id": 0x200, "can_mask": 0x7FF, "extended": False}])
            try:
                time.sleep(0.2)
                ids = [0x300, 0x300, 0x200, 0x300, 0x200] + ([0x300] if filtered_last else [])
                for frame_id in ids:
                    car.send(can.Message(arbitration_id=frame_id, data=b"\x01", is_extended_id=False))
                time.sleep(0.2)  # the whole burst waits in the socket: the first read takes all of it
                first = bus.recv(WAIT_S)  # the first match; the frames behind it stay in python-can's buffer
                rest = []
                while (msg := bus.recv(0)) is not None:
                    rest.append(msg)
                got = [m.arbitration_id for m in [first, *rest] if m is not None]
                assert got == [0x200, 0x200]
            finally:
                bus.shutdown()
    finally:
        served.shutdown()
        car.shutdown()
