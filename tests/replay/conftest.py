"""Fixtures of the replay tests (the helpers are in replaykit.py, imported only where used: the vcan test
runs in the qemu VM, where every import costs seconds)."""

from __future__ import annotations

import itertools
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

_logs = itertools.count()


@pytest.fixture
def synthetic_log(tmp_path: Path) -> Callable[..., Any]:
    """`synthetic_log(seconds=1.0, config=None)`: a drive log written here (`replaykit.write_synthetic_log`)."""
    from replaykit import lms_config, write_synthetic_log

    def make(seconds: float = 1.0, config: Any = None, **kwargs: Any) -> Any:
        config = config or lms_config()
        return write_synthetic_log(tmp_path / f"drive-{next(_logs)}.mcap", config, seconds=seconds, **kwargs)

    return make
