"""The daemon's bounded shutdown steps: a step past its deadline is cancelled, and nothing is left unretrieved."""

from __future__ import annotations

import asyncio
import contextlib
import gc
from typing import Any

from daemon.service.daemon import _bounded


async def _slow_to_cancel(stop_s: float) -> None:
    """A task that, cancelled, still needs `stop_s` to finish (a cycle busy on a starved machine)."""
    try:
        await asyncio.sleep(3600)
    except asyncio.CancelledError:
        await asyncio.shield(asyncio.sleep(stop_s))
        raise


async def test_a_gather_cancelled_at_its_deadline_leaves_no_exception_unretrieved() -> None:
    loop = asyncio.get_running_loop()
    reported: list[dict[str, Any]] = []
    previous = loop.get_exception_handler()
    loop.set_exception_handler(lambda _loop, context: reported.append(context))
    try:
        task = asyncio.create_task(_slow_to_cancel(0.3))
        await asyncio.sleep(0)
        await _bounded("a slow task", asyncio.gather(task, return_exceptions=True), 0.05)
        assert not task.done()  # still stopping after the bounded wait: the gather ends later, unawaited
        with contextlib.suppress(asyncio.CancelledError):
            await asyncio.wait_for(asyncio.shield(task), 2.0)
        assert task.cancelled()
        for _ in range(3):  # the gather's callbacks run, then the last references go
            await asyncio.sleep(0)
        del task
        gc.collect()
    finally:
        loop.set_exception_handler(previous)
    assert reported == []


async def test_a_step_within_its_deadline_is_awaited_and_its_failure_is_reported(caplog: Any) -> None:
    async def fails() -> None:
        raise RuntimeError("link gone")

    await _bounded("a failing step", fails(), 1.0)
    assert "stopping a failing step failed: link gone" in caplog.text
