"""`LoopNotifier`: python-can's `Notifier`, reading a bus that has a file descriptor on the event loop itself.

python-can's own notifier, given a loop and a bus with `fileno()` (SocketCAN; the socketcand client here),
watches the descriptor with `loop.add_reader` and takes ONE frame per readiness: frames that came in the
same read wait for the next one (python-can's socketcand client parses a whole TCP read into a buffer), and
an exception from the bus escapes into the loop, which logs it and calls the reader again at once, for ever
(a server that closed the connection reads as ready). This one takes every frame that is ready in one
wake-up, and on a bus error removes the reader and tells the listeners (`on_error`), as the thread does.

A bus without a descriptor (python-can's `virtual`) is read by python-can's thread, unchanged.
"""

from __future__ import annotations

import logging

import can

log = logging.getLogger(__name__)

MAX_FRAMES_PER_WAKEUP = 1000
"""Bounds one wake-up, so that a flooded bus cannot keep the event loop from everything else."""


class LoopNotifier(can.Notifier):
    def _on_message_available(self, bus: can.BusABC) -> None:
        try:
            for _ in range(MAX_FRAMES_PER_WAKEUP):
                msg = bus.recv(0)
                if msg is None:
                    return
                self._on_message_received(msg)
        except Exception as exc:  # the bus failed (e.g. the server closed it): stop reading, tell the listeners
            self.exception = exc
            self._stop_reading(bus)
            if not self._on_error(exc):
                log.error("CAN bus %s: %s", bus.channel_info, exc)

    def _stop_reading(self, bus: can.BusABC) -> None:
        assert self._loop is not None  # readers are added only with a loop
        try:
            fd = bus.fileno()
        except Exception:  # a closed socket has no descriptor any more: nothing is registered under it
            return
        self._loop.remove_reader(fd)
        if fd in self._readers:
            self._readers.remove(fd)
