"""Trigger scans and cycles in the daemon: one cycle per trigger scan, never two, also when a flood is coalesced."""

from __future__ import annotations

import asyncio
from typing import Any

from daemon.core.clock import ManualClock
from daemon.core.config.schema import AppConfig
from daemon.runtime.navigator import Navigator
from daemon.service.daemon import MIN_INLINE_GAP_NS, NavDaemon
from daemon.service.notify import Notifier
from drivers.sick.link import ReceivedScan
from drivers.sick.lms.scan import LmsScan, make_scan_telegram, scan_from_telegram


class _NoApi:
    def publish(self, key: str, message: Any) -> None:
        pass


def _received(sensor: str, recv_ns: int) -> ReceivedScan[LmsScan]:
    scan = scan_from_telegram(make_scan_telegram([5.0] * 541))
    return ReceivedScan(sensor, scan, recv_ns, recv_ns)


async def test_a_coalesced_trigger_overtaken_by_an_inline_cycle_is_not_planned_again(
        loopback_config: AppConfig) -> None:
    clock = ManualClock()
    daemon = NavDaemon(loopback_config, clock=clock, notifier=Notifier(None), api=_NoApi())  # type: ignore[arg-type]
    nav = daemon.nav = Navigator(loopback_config, planning=object())  # type: ignore[arg-type]  # cycles recorded below
    trigger = nav.trigger
    assert trigger is not None
    planned: list[int] = []

    def cycle(now_ns: int, vehicle: object, trigger_name: str) -> None:
        nav.mailboxes[trigger].take()
        planned.append(nav._recv_ns[trigger])

    nav.cycle = cycle  # type: ignore[method-assign, assignment]
    nav.decide = nav.warn = lambda result, wall_ns: []  # type: ignore[method-assign]
    clock.set(clock.monotonic_ns() + MIN_INLINE_GAP_NS)
    daemon._on_scan(_received(trigger, clock.monotonic_ns()))  # inline: the first cycle
    cycles = asyncio.create_task(daemon._cycles())  # the fallback timer counts from that cycle: not due here
    try:
        clock.set(clock.monotonic_ns() + MIN_INLINE_GAP_NS // 10)
        daemon._on_scan(_received(trigger, clock.monotonic_ns()))  # too soon: handed to the cycle task
        clock.set(clock.monotonic_ns() + MIN_INLINE_GAP_NS)
        daemon._on_scan(_received(trigger, clock.monotonic_ns()))  # inline again, before that task ran
        for _ in range(5):
            await asyncio.sleep(0)
        assert len(planned) == len(set(planned)) == 2, f"trigger scans planned: {planned}"
        clock.set(clock.monotonic_ns() + MIN_INLINE_GAP_NS // 10)
        daemon._on_scan(_received(trigger, clock.monotonic_ns()))  # too soon, and nothing overtakes it
        for _ in range(5):
            await asyncio.sleep(0)
        assert len(planned) == len(set(planned)) == 3, f"trigger scans planned: {planned}"
    finally:
        cycles.cancel()
        await asyncio.gather(cycles, return_exceptions=True)
