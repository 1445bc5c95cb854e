"""When the daemon plans, as rules on given times: the service follows them live, fast replay on recorded time.

- A trigger scan's delivery runs its cycle at once, unless the previous cycle began less than
  `MIN_INLINE_GAP_NS` before (a flooding trigger sensor): then the scan is left to the cycle task, which
  coalesces such triggers into one cycle. A cycle run at once takes the place of a coalesced trigger still
  waiting (it plans from the newest trigger scan): one scan never gets two decisions.
- The cycle task waits for a coalesced trigger, or until `daemon.fallback_cycle_s` after the cycle that had
  begun when it started waiting. Woken, it runs the coalesced trigger's cycle, else a `timer` cycle when no
  cycle began for `fallback_cycle_s`; then it asks the warning board for repeats that are due
  (`Navigator.tick`) and waits again. Its first wait ends at once (no cycle yet): a daemon that just started
  runs a `timer` cycle, and one every `fallback_cycle_s` until the trigger sensor streams.

`daemon.service.daemon.NavDaemon` implements these rules with asyncio tasks (`_on_scan`, `_cycles`);
`CycleTimer` is the cycle task as a state machine for code that moves time itself (fast replay). The round
trip test (tests/replay/test_round_trip.py) holds the two to the same decisions.
"""

from __future__ import annotations

from typing import Literal

MIN_INLINE_GAP_NS = 10_000_000
"""Trigger scans closer than this to the previous cycle (half the LMS151's period) wait for the cycle task."""

Wake = Literal["trigger", "timer"]


class CycleTimer:
    """The cycle task of the daemon, driven by the caller's times.

        timer = CycleTimer(fallback_ns)
        if timer.trigger(now):          # a trigger scan was delivered at `now`
            run the cycle; timer.began(now)
        while timer.wake_ns <= next_event_ns:
            what = timer.wake(timer.wake_ns)    # "trigger", "timer" or None: run that cycle (and began())
            ... then Navigator.tick(), then timer.rearm(now)
    """

    def __init__(self, fallback_ns: int) -> None:
        if fallback_ns <= 0:
            raise ValueError(f"fallback_ns must be positive, got {fallback_ns}")
        self.fallback_ns = fallback_ns
        self.started_ns: int | None = None
        """When the newest cycle began; None before the first (the service's 0 on its monotonic clock, long
        before any time it reads)."""
        self.wake_ns = 0
        """When the cycle task wakes next (its first wait ends at once)."""
        self.pending = False
        """A coalesced trigger waits for the cycle task."""

    def trigger(self, now_ns: int) -> bool:
        """A trigger scan delivered at `now_ns`: True when its delivery runs the cycle; else it is coalesced."""
        if self.started_ns is None or now_ns - self.started_ns >= MIN_INLINE_GAP_NS:
            return True
        self.pending = True
        self.wake_ns = min(self.wake_ns, now_ns)
        return False

    def began(self, now_ns: int) -> None:
        """A cycle began at `now_ns` (inline or from the cycle task): it plans from the newest trigger scan, so
        a coalesced trigger still waiting is served."""
        self.started_ns = now_ns
        self.pending = False

    def wake(self, now_ns: int) -> Wake | None:
        """The cycle task wakes at `now_ns`: the cycle it runs (`trigger`, `timer`) or None; `rearm` after."""
        if self.pending:
            self.pending = False
            return "trigger"
        if self.started_ns is None or now_ns - self.started_ns >= self.fallback_ns:
            return "timer"
        return None

    def rearm(self, now_ns: int) -> None:
        """The cycle task waits again from `now_ns`: until `fallback_ns` after the newest cycle began."""
        self.wake_ns = now_ns if self.started_ns is None else max(now_ns, self.started_ns + self.fallback_ns)
