"""`CycleTimer`: the daemon's cycle task as a state machine on given times (what fast replay moves)."""

from __future__ import annotations

import pytest

from daemon.runtime.schedule import MIN_INLINE_GAP_NS, CycleTimer

MS = 1_000_000


def test_the_first_wait_ends_at_once_with_a_timer_cycle_then_one_every_fallback() -> None:
    timer = CycleTimer(100 * MS)
    assert timer.wake_ns == 0
    now = 5 * MS
    assert timer.wake(now) == "timer"
    timer.began(now)
    timer.rearm(now)
    assert timer.wake_ns == now + 100 * MS
    assert timer.wake(timer.wake_ns) == "timer"


def test_a_trigger_runs_inline_unless_a_cycle_began_just_before_then_it_is_coalesced() -> None:
    timer = CycleTimer(100 * MS)
    timer.began(1_000 * MS)
    timer.rearm(1_000 * MS)
    assert timer.trigger(1_000 * MS + MIN_INLINE_GAP_NS)  # far enough: its delivery runs the cycle
    timer.began(1_000 * MS + MIN_INLINE_GAP_NS)
    soon = 1_000 * MS + MIN_INLINE_GAP_NS + 2 * MS
    assert not timer.trigger(soon)  # a flood: left to the cycle task, which wakes now
    assert timer.pending and timer.wake_ns == soon
    assert timer.trigger(soon + MS) is False  # a second one coalesces into the same wake-up
    assert timer.wake(soon + MS) == "trigger"
    assert not timer.pending
    timer.began(soon + MS)
    timer.rearm(soon + MS)
    assert timer.wake_ns == soon + MS + 100 * MS


def test_a_wake_before_the_fallback_runs_nothing() -> None:
    timer = CycleTimer(100 * MS)
    timer.began(10 * MS)
    assert timer.wake(50 * MS) is None
    timer.rearm(50 * MS)
    assert timer.wake_ns == 110 * MS


def test_the_fallback_must_be_positive() -> None:
    with pytest.raises(ValueError, match="fallback_ns must be positive"):
        CycleTimer(0)


def test_an_inline_cycle_takes_the_place_of_a_coalesced_trigger_still_waiting() -> None:
    """Scan A runs inline, B comes 2 ms later (coalesced), C comes before the cycle task woke but 10 ms after
    A's cycle: C's inline cycle plans from the newest scan, so the cycle task must not decide on C again."""
    timer = CycleTimer(100 * MS)
    assert timer.trigger(1_000 * MS)
    timer.began(1_000 * MS)
    assert not timer.trigger(1_002 * MS) and timer.pending
    assert timer.trigger(1_000 * MS + MIN_INLINE_GAP_NS)
    timer.began(1_000 * MS + MIN_INLINE_GAP_NS)
    assert not timer.pending
    assert timer.wake(1_000 * MS + MIN_INLINE_GAP_NS) is None  # the cycle task wakes to nothing to do
