"""Where a replay is in its log: the window it plays, its loops, its speed and pauses, on the host's clock.

    window = Window.of(log, start_s=5.0, end_s=20.0)   # log ns [start, end), seconds from the log's start
    timeline = Timeline(window, speed=2.0, loop=True)
    timeline.start(now_ns)                             # host monotonic ns at which replay time 0 plays
    timeline.position(now_ns)   -> replay ns (0 .. span each loop, loops added), None before start()
    timeline.host_ns(replay_ns) -> when that replay instant plays (host monotonic ns), None while paused
    timeline.pause(now_ns); timeline.resume(now_ns)

Replay time r counts from 0 at the window's start and keeps growing across loops: loop k plays log time
`window.start_ns + r - k * span`. Integer arithmetic with `host_ns` rounded up and `position` rounded down,
so `position(host_ns(r)) >= r`: an instant asked for at the time given for it is always due.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from dataclasses import dataclass
from typing import Any

from daemon.core.clock import NS_PER_S, seconds_to_ns

END_PADDING_NS = 1
"""A window's end is one ns past its last message: that message plays in the loop it belongs to."""


@dataclass(frozen=True)
class Window:
    """The part of a log a replay plays: log ns `[start_ns, end_ns)`."""

    start_ns: int
    end_ns: int
    log_start_ns: int
    """The log's first message (seconds in `--start`/`--end` count from it)."""

    @classmethod
    def of(cls, log: Any, start_s: float | None = None, end_s: float | None = None) -> Window:
        """The window of a `DriveLog` (ValueError for an empty log or an empty window)."""
        first, last = log.start_ns, log.end_ns
        if first is None or last is None:
            raise ValueError("the drive log holds no messages")
        start = first if start_s is None else first + seconds_to_ns(start_s)
        end = last + END_PADDING_NS if end_s is None else min(last + END_PADDING_NS, first + seconds_to_ns(end_s))
        if start_s is not None and start_s < 0:
            raise ValueError(f"--start {start_s:g}: must be 0 or more (seconds from the log's start)")
        if end <= start:
            raise ValueError(f"the window is empty: start {(start - first) / NS_PER_S:.3f} s, end "
                             f"{(end - first) / NS_PER_S:.3f} s, the log lasts {(last - first) / NS_PER_S:.3f} s")
        return cls(start, end, first)

    @property
    def span_ns(self) -> int:
        return self.end_ns - self.start_ns

    def offset_s(self, log_ns: int) -> float:
        """Seconds from the log's start (what `--start` and the progress show)."""
        return (log_ns - self.log_start_ns) / NS_PER_S


class Timeline:
    """Replay time on the host's monotonic clock: started, paused, resumed, at a speed."""

    def __init__(self, window: Window, *, speed: float = 1.0, loop: bool = False) -> None:
        if not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"speed must be a positive number, got {speed}")
        self.window = window
        self.speed = speed
        self.loop = loop
        self._origin_r = 0
        self._origin_host: int | None = None
        self._running = False
        self._changed: asyncio.Event | None = None

    # ------------------------------------------------------------------------------------------ state
    @property
    def started(self) -> bool:
        return self._origin_host is not None

    @property
    def paused(self) -> bool:
        return self.started and not self._running

    def start(self, now_ns: int) -> None:
        if self.started:
            return
        self._origin_host, self._origin_r, self._running = now_ns, 0, True
        self._notify()

    def pause(self, now_ns: int) -> None:
        if self._running:
            self._origin_r = self.position(now_ns) or 0
            self._origin_host = now_ns
            self._running = False
            self._notify()

    def resume(self, now_ns: int) -> None:
        if self.started and not self._running:
            self._origin_host, self._running = now_ns, True
            self._notify()

    def toggle(self, now_ns: int) -> bool:
        """Pause or resume; True when paused now."""
        if self._running:
            self.pause(now_ns)
        else:
            self.resume(now_ns)
        return self.paused

    # ------------------------------------------------------------------------------------------ times
    def position(self, now_ns: int) -> int | None:
        """Replay ns at host time `now_ns` (None before `start`)."""
        if self._origin_host is None:
            return None
        if not self._running:
            return self._origin_r
        return self._origin_r + math.floor((now_ns - self._origin_host) * self.speed)

    def host_ns(self, replay_ns: int) -> int | None:
        """Host monotonic ns at which `replay_ns` plays; None before `start` and while paused."""
        if self._origin_host is None or not self._running:
            return None
        return self._origin_host + math.ceil((replay_ns - self._origin_r) / self.speed)

    def replay_ns(self, log_ns: int, loop_index: int = 0) -> int:
        """The replay instant of `log_ns` in loop `loop_index`."""
        return log_ns - self.window.start_ns + loop_index * self.window.span_ns

    def loop_of(self, replay_ns: int) -> int:
        return max(0, replay_ns // self.window.span_ns)

    def finished(self, now_ns: int) -> bool:
        """True once the window has played through (never when looping)."""
        position = self.position(now_ns)
        return not self.loop and position is not None and position >= self.window.span_ns

    # ----------------------------------------------------------------------------------------- waiting
    async def sleep_until(self, replay_ns: int, now: Any) -> None:
        """Wait until `replay_ns` plays (`now()` reads the host monotonic ns); wakes on pause, resume and
        start to compute again, so a pause holds every waiter."""
        while True:
            target = self.host_ns(replay_ns)
            current = now()
            if target is not None and target <= current:
                return
            event = self._event()
            timeout = None if target is None else (target - current) / NS_PER_S
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(event.wait(), timeout)

    def _event(self) -> asyncio.Event:
        if self._changed is None or self._changed.is_set():
            self._changed = asyncio.Event()
        return self._changed

    def _notify(self) -> None:
        if self._changed is not None:
            self._changed.set()
