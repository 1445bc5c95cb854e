"""One exception tree: every error raised on purpose is an Atlascar2Error, under one base per package."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import pytest

from daemon.core.errors import Atlascar2Error
from daemon.recording.errors import RecordingError
from daemon.replay.errors import ReplayError
from drivers.obd2.errors import CanDriverError
from drivers.sick.errors import DecodeError, LinkClosed, LinkError, LinkTimeout, ProtocolError, SickError
from planner.errors import PlannerError

BASES = {"drivers.sick": SickError, "drivers.obd2": CanDriverError, "planner": PlannerError,
         "daemon.recording": RecordingError, "daemon.replay": ReplayError}


def _project_exceptions() -> list[type[BaseException]]:
    found: set[type[BaseException]] = set()
    for package in ("daemon", "drivers", "planner", "sim"):
        root = importlib.import_module(package)
        for info in pkgutil.walk_packages(root.__path__, f"{package}."):
            if info.name.endswith("__main__"):
                continue
            module = importlib.import_module(info.name)
            found.update(obj for _, obj in inspect.getmembers(module, inspect.isclass)
                         if issubclass(obj, BaseException) and obj.__module__ == info.name)
    return sorted(found, key=lambda cls: f"{cls.__module__}.{cls.__qualname__}")


@pytest.mark.parametrize("error", _project_exceptions(), ids=lambda cls: f"{cls.__module__}.{cls.__name__}")
def test_every_error_belongs_to_its_packages_family(error: type[BaseException]) -> None:
    assert issubclass(error, Atlascar2Error)
    for prefix, base in BASES.items():
        if error.__module__.startswith(prefix + "."):
            assert issubclass(error, base), f"{error.__name__} is not a {base.__name__}"


def test_a_link_failure_is_not_a_codec_error() -> None:
    for error in (LinkTimeout, LinkClosed):
        assert issubclass(error, LinkError) and issubclass(error, SickError)
        assert not issubclass(error, ProtocolError)
    assert issubclass(DecodeError, ProtocolError) and not issubclass(DecodeError, LinkError)
