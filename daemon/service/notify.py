"""systemd's notify protocol (sd_notify(3)) without a dependency: datagrams to $NOTIFY_SOCKET.

    notifier = Notifier.from_environment()      # inactive (every call a no-op) outside systemd
    notifier.notify(READY=1, STATUS="streaming")
    notifier.watchdog_interval_s                # half of $WATCHDOG_USEC, or None when no watchdog is asked for

`NOTIFY_SOCKET` is a filesystem path or, starting with `@`, a Linux abstract socket name. `WATCHDOG_USEC`
applies only when `WATCHDOG_PID` is unset or this process's pid. A failed send is logged once and never raised:
a daemon must not die because its supervisor's socket went away. Sends never block: the notifier is called on
the event loop, and a datagram socket whose reader has fallen behind (its queue holds only
`net.unix.max_dgram_qlen` datagrams, 10 by default) would otherwise stall every cycle; such a message is
dropped and counted in `dropped` (a lost `WATCHDOG=1` is replaced by the next one, half a timeout later).
"""

from __future__ import annotations

import logging
import os
import socket

log = logging.getLogger(__name__)


class Notifier:
    def __init__(self, address: str | None, watchdog_usec: int | None = None) -> None:
        self.address = address
        self.watchdog_usec = watchdog_usec
        self._socket: socket.socket | None = None
        self._warned = False
        self.dropped = 0
        """Messages not sent because the supervisor's socket queue was full."""
        if address:
            self._socket = socket.socket(socket.AF_UNIX,
                                         socket.SOCK_DGRAM | socket.SOCK_CLOEXEC | socket.SOCK_NONBLOCK)
        self._target = ("\0" + address[1:]) if address and address.startswith("@") else address

    @classmethod
    def from_environment(cls, environ: dict[str, str] | None = None) -> Notifier:
        env = os.environ if environ is None else environ
        usec: int | None = None
        pid = env.get("WATCHDOG_PID")
        if env.get("WATCHDOG_USEC") and (not pid or pid == str(os.getpid())):
            try:
                usec = int(env["WATCHDOG_USEC"])
            except ValueError:
                log.warning("ignoring WATCHDOG_USEC=%r: not a number", env["WATCHDOG_USEC"])
            usec = usec if usec and usec > 0 else None
        return cls(env.get("NOTIFY_SOCKET") or None, usec)

    @property
    def active(self) -> bool:
        return self._socket is not None

    @property
    def watchdog_interval_s(self) -> float | None:
        """How often to send WATCHDOG=1: half the timeout systemd set, as sd_watchdog_enabled(3) advises."""
        return None if self.watchdog_usec is None else self.watchdog_usec / 2e6

    def notify(self, **fields: object) -> bool:
        """Send `KEY=value` lines (`READY=1`, `STATUS=...`, `WATCHDOG=1`, `STOPPING=1`); False if not sent."""
        if self._socket is None or self._target is None:
            return False
        text = "\n".join(f"{key}={str(value).replace(chr(10), ' ')}" for key, value in fields.items())
        try:
            self._socket.sendto(text.encode(), self._target)
            return True
        except BlockingIOError:
            self.dropped += 1
            if self.dropped == 1 or self.dropped % 100 == 0:
                log.warning("systemd is not reading %s: %d notification(s) dropped so far", self.address,
                            self.dropped)
            return False
        except OSError as exc:
            if not self._warned:
                log.warning("cannot notify systemd at %s: %s", self.address, exc)
                self._warned = True
            return False

    def close(self) -> None:
        if self._socket is not None:
            self._socket.close()
            self._socket = None
