"""Fixtures of the replay tests (the helpers are in replaykit.py)."""

from __future__ import annotations

import itertools
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from replaykit import SyntheticLog, lms_config, write_synthetic_log

from daemon.core.config import AppConfig

_logs = itertools.count()


@pytest.fixture
def synthetic_log(tmp_path: Path) -> Callable[..., SyntheticLog]:
    """`synthetic_log(seconds=1.0, config=None)`: a drive log written here (see `write_synthetic_log`)."""

    def make(seconds: float = 1.0, config: AppConfig | None = None, **kwargs: Any) -> SyntheticLog:
        config = config or lms_config()
        return write_synthetic_log(tmp_path / f"drive-{next(_logs)}.mcap", config, seconds=seconds, **kwargs)

    return make


