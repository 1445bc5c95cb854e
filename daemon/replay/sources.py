"""A recorded sensor as an emulator's scan source: each scan sent when its replay instant plays.

    source = PacedScans(lambda: recorded_scans(...), timeline)
    emulator.source = source
    emulator.pacer = source.due_after        # the emulator streams on the recording's schedule

The emulator asks `due_after` when its next telegram is due (host monotonic ns, on the emulator's clock),
sleeps until then and asks `next_scan(due_ns)`: the newest scan whose replay instant has come. Scans it is
too late for are skipped and counted (a device never sends a backlog), so the daemon sees the recorded
timing, the recorded gaps (a stalled sensor stays silent) and, at a speed factor, the same scans faster.
While the timeline is paused or not started, nothing is due. Reading is forward only: one client per
emulator (the daemon).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

from daemon.replay.streams import RecordedScan
from daemon.replay.timeline import Timeline


class PacedScans:
    """Scans of one sensor's window, looping with the timeline."""

    def __init__(self, scans: Callable[[], Iterator[RecordedScan]], timeline: Timeline) -> None:
        self._open = scans
        self.timeline = timeline
        self.sent = 0
        self.skipped = 0
        """Scans passed over because the emulator woke after a newer one was due."""
        self.exhausted = False
        self._loop = 0
        self._iter = scans()
        self._yielded_this_loop = False
        self._next: tuple[int, Any] | None = None
        self._advance()

    def _advance(self) -> None:
        """Move to the next scan of the window (the next loop's first when looping), or mark the end."""
        while True:
            item = next(self._iter, None)
            if item is not None:
                self._yielded_this_loop = True
                self._next = (self.timeline.replay_ns(item.log_ns, self._loop), item.scan)
                return
            if not self.timeline.loop or not self._yielded_this_loop:
                self._next = None
                self.exhausted = True
                return
            self._loop += 1
            self._iter = self._open()
            self._yielded_this_loop = False

    def due_after(self, previous_ns: int) -> int | None:
        """Host time at which the next scan is due; None before the start, while paused, after the end."""
        if self._next is None:
            return None
        return self.timeline.host_ns(self._next[0])

    def next_scan(self, due_ns: int) -> Any | None:
        """The newest scan due at `due_ns` (older ones skipped), or None when none is."""
        position = self.timeline.position(due_ns)
        if position is None or self._next is None or self._next[0] > position:
            return None
        scan = self._next[1]
        self._advance()
        while self._next is not None and self._next[0] <= position:
            self.skipped += 1
            scan = self._next[1]
            self._advance()
        self.sent += 1
        return scan

    @property
    def next_replay_ns(self) -> int | None:
        return None if self._next is None else self._next[0]
