"""python-can's `socketcand` client, as the daemon opens it (`drivers.obd2.bus.open_bus`).

It is python-can's own `SocketCanDaemonBus` with two changes that leave the protocol alone:
- when the server closes the connection, python-can's `recv` does not notice: the socket reads as ready and
  empty, and `recv(timeout)` spins on it for the whole timeout, every time (one core at 100 % for as long as
  the process runs on after the emulator stopped). Here `recv` raises `can.CanOperationError` instead, so
  the notifier reports the error to the driver (`DriverStatus.last_error`) and stops, and the vehicle state
  goes stale with that reason;
- TCP_NODELAY is set, so that a flow-control frame right behind a request is not held back by Nagle's
  algorithm (socketcand sets it on its side too);
- `fileno()` gives the TCP socket, so that a notifier on an event loop watches it there
  (`drivers.obd2.notifier.LoopNotifier`) instead of a thread handing every frame over to the loop (a
  wake-up of the loop and a GIL hand-over per frame); and frames that the receive filters drop are skipped
  inside one call while more are buffered, so `recv(0)` does not answer None with matching frames still
  waiting in python-can's buffer (python-can's `recv` gives up on the first dropped frame when the timeout
  is 0, and no readiness would come for the rest: they were read from the socket already).
And python-can's warning "Got incomplete message => waiting for more data", which it logs whenever a read
ends inside an element (dozens of times a second on a busy bus: TCP has no message boundaries), is dropped.
"""

from __future__ import annotations

import logging
import socket
from typing import Any

import can
from can.interfaces.socketcand.socketcand import SocketCanDaemonBus

_PARTIAL_READ = "Got incomplete message => waiting for more data"


class _NotAWarning(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return record.msg != _PARTIAL_READ


logging.getLogger(SocketCanDaemonBus.__module__).addFilter(_NotAWarning())


class SocketcandBus(SocketCanDaemonBus):
    def __init__(self, channel: str, host: str, port: int, **kwargs: Any) -> None:
        super().__init__(channel=channel, host=host, port=port, **kwargs)
        self._tcp().setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def _tcp(self) -> socket.socket:
        return self._SocketCanDaemonBus__socket  # type: ignore[attr-defined]  # private in python-can

    def _buffered(self) -> int:
        return len(self._SocketCanDaemonBus__message_buffer)  # type: ignore[attr-defined]  # private in python-can

    def fileno(self) -> int:
        return self._tcp().fileno()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        msg, _ = super()._recv_internal(timeout)
        while msg is not None and not self._matches_filters(msg) and self._buffered():
            msg, _ = super()._recv_internal(0)  # from the buffer: no system call
        if msg is None and self._closed_by_server():
            raise can.CanOperationError(f"{self.channel_info}: the socketcand server closed the connection")
        return msg, False  # BusABC.recv applies the filters to the last one

    def _closed_by_server(self) -> bool:
        try:
            return self._tcp().recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT) == b""
        except (BlockingIOError, InterruptedError):
            return False
        except OSError:
            return True
