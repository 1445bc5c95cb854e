"""An emulator's scans in a HIL replay: the recorded ones on the timeline, the first one held before them."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from daemon.core.clock import NS_PER_S, Clock
from daemon.replay.timeline import Timeline


class HeldStart:
    """An emulator's pacer and scan source: the recorded scans on the timeline, and until the first of them
    plays, the window's first scan again and again at the device's period.

    A device streams from the moment a client subscribes, and the daemon's links treat silence as a dead
    device (STALE after their silence limit, then a reconnect and a new start-up exchange). So while the
    replay waits for the daemon's start-up to finish, and after the start until the sensor's first recorded
    scan is due (a log recorded by a daemon begins with its own start-up: the CAN frames come first, the
    scans a second later), the sensor stands still at the drive's first instant rather than falls silent.
    Before the start no CAN frame has played, so the daemon holds its decisions (the speed is unknown)."""

    def __init__(self, paced: Any, first_scan: Any, timeline: Timeline, clock: Clock) -> None:
        self.paced = paced
        self.first_scan = first_scan
        self.timeline = timeline
        self.clock = clock
        self.period_s: Callable[[], float] = lambda: 0.02
        self.held = 0
        """Scans sent before the first recorded one."""

    @property
    def holding(self) -> bool:
        return self.first_scan is not None and self.paced.sent == 0

    def due_after(self, previous_ns: int) -> int | None:
        real: int | None = self.paced.due_after(previous_ns) if self.timeline.started else None
        if not self.holding:
            return real
        hold = max(previous_ns + int(self.period_s() * NS_PER_S), self.clock.monotonic_ns())
        return hold if real is None else min(real, hold)

    def next_scan(self, due_ns: int) -> Any | None:
        if self.timeline.started:
            scan = self.paced.next_scan(due_ns)
            if scan is not None or not self.holding:
                return scan
        self.held += 1
        return self.first_scan
