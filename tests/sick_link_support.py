"""Helpers shared by the SICK link tests (LMS1xx and LD-MRS clients against their emulators)."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Sequence
from typing import Any

import pytest

from drivers.sick.emulator import DeviceEmulator
from drivers.sick.link import LinkState, ReceivedScan, SensorLink, StateChange


async def wait_until(predicate: Callable[[], bool], timeout_s: float, what: str) -> float:
    """Poll until `predicate()`; returns the seconds it took, fails the test after `timeout_s`."""
    start = time.monotonic()
    while not predicate():
        if time.monotonic() - start > timeout_s:
            pytest.fail(f"{what}: not within {timeout_s} s")
        await asyncio.sleep(0.01)
    return time.monotonic() - start


async def check_quick_recovery_after_stall(emulator: DeviceEmulator, client: SensorLink[Any],
                                           scans: Sequence[ReceivedScan[Any]], states: Sequence[StateChange],
                                           first_requests: Callable[[], int]) -> None:
    """Stall a streaming device for 1 s: the link goes STALE, reconnects while the device is still hung and
    streams again soon after the stall ends, on that first new connection (no ERROR from a request timeout).

    The client should have a long request timeout (3 s) so that waiting it out would miss the bound by > 1 s.
    `first_requests()` counts the connection's first request as the emulator received it: it must have been
    asked at least twice since the stall (while hung, and again).
    """
    await wait_until(lambda: len(scans) >= 2, 5.0, "first scans")
    stall_start = time.monotonic_ns()
    emulator.stall(1.0)
    before = first_requests()
    await wait_until(lambda: client.state is LinkState.STALE, 2.0, "stale")
    stall_end = stall_start + 1_000_000_000
    await asyncio.sleep(max(0.0, (stall_end - time.monotonic_ns()) / 1e9))
    took = await wait_until(lambda: any(s.recv_ns > stall_end for s in scans), 3.0, "streaming after the stall")
    assert took < 1.4
    after = [s.state for s in states if s.at_ns > stall_start]
    assert LinkState.ERROR not in after  # recovered on the first new connection, no timeout
    assert after[-3:] == [LinkState.CONNECTING, LinkState.CONFIGURING, LinkState.STREAMING]
    assert first_requests() - before >= 2  # asked while hung, asked again
