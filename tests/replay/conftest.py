"""Fixtures of the replay tests (the helpers are in replaykit.py, imported only where used: the vcan test
runs in the qemu VM, where every import costs seconds)."""

from __future__ import annotations

import asyncio
import itertools
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

_logs = itertools.count()


@pytest.fixture(scope="session")
def recorded_drive(tmp_path_factory: pytest.TempPathFactory) -> Any:
    """A drive of the emulated car with the daemon on it, recorded once per session (`livedrive.LiveDrive`):
    recorded on an event loop of its own, in a thread, so that no test's loop is touched."""
    from concurrent.futures import ThreadPoolExecutor

    from livedrive import record_live_drive

    path = tmp_path_factory.mktemp("drive") / "drive.mcap"
    with ThreadPoolExecutor(1) as pool:
        return pool.submit(asyncio.run, record_live_drive(path, seconds=2.0)).result()


@pytest.fixture
def synthetic_log(tmp_path: Path) -> Callable[..., Any]:
    """`synthetic_log(seconds=1.0, config=None)`: a drive log written here (`replaykit.write_synthetic_log`)."""
    from replaykit import lms_config, write_synthetic_log

    def make(seconds: float = 1.0, config: Any = None, **kwargs: Any) -> Any:
        config = config or lms_config()
        return write_synthetic_log(tmp_path / f"drive-{next(_logs)}.mcap", config, seconds=seconds, **kwargs)

    return make
