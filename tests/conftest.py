"""Test-suite set-up: the network guard, paths to the shared data, and common fixtures."""

from __future__ import annotations

import asyncio
import os
import sys
import time
from collections.abc import Awaitable, Callable
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
SHARED_DATA = ROOT.parent / "shared" / "data"

sys.path.insert(0, str(TESTS))
from netguard import guard  # noqa: E402

pytest_plugins = ("leakcheck",)
from calibration import CALIBRATION_ADDITIONS, NOMINAL_CALIBRATION_S, calibration_loop_s, machine_slowdown  # noqa: E402


def pytest_configure(config: pytest.Config) -> None:
    # In CI the property tests draw the same examples on every run (a red CI then always means a change, never
    # a lucky draw); locally they explore new ones each time. Not imported where the plugin is off (the VM).
    if config.pluginmanager.has_plugin("hypothesispytest"):
        from hypothesis import settings

        settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
        if os.environ.get("CI"):
            settings.load_profile("ci")


guard.install()
# Python subprocesses (the daemon, emulators, the CLI) get the same guard through sitecustomize.
os.environ["PYTHONPATH"] = os.pathsep.join(
    [str(TESTS / "netguard" / "site")] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])
# Compiled numba code goes where the demo and the daemon find it (daemon.core.jit): one cache, so that
# `make demo` after `make test` starts without compiling; several source fingerprints live side by side.


@pytest.fixture(autouse=True)
def _network_guard() -> object:
    """Fail a test that tried to reach a non-loopback address, even if the code swallowed the error."""
    before = len(guard.violations)
    yield
    new = guard.violations[before:]
    if new:
        pytest.fail("; ".join(new), pytrace=False)


@pytest.hookimpl(trylast=True)  # after pytest-timeout's own pytest_configure has read its settings
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """pytest-timeout is the suite's hang guard, not a speed test: its limits (120 s by default, or a test's
    `timeout` marker) are stretched by the machine's measured slowdown, as the protocol timeouts are, so that
    a slow or busy machine (a cold numba cache compiled under x5 load took over 120 s) fails only on a hang."""
    slowdown = machine_slowdown()
    if slowdown <= 1.0 or not config.pluginmanager.has_plugin("timeout"):
        return
    default = getattr(config, "_env_timeout", None)
    if default:
        config._env_timeout = default * slowdown  # type: ignore[attr-defined]  # pytest-timeout's setting
    for item in items:
        marker = item.get_closest_marker("timeout")
        seconds = marker.args[0] if marker is not None and marker.args else None
        if isinstance(seconds, (int, float)) and seconds > 0:
            item.add_marker(pytest.mark.timeout(seconds * slowdown), append=False)


def pytest_report_header() -> str:
    return (f"calibration: {CALIBRATION_ADDITIONS:,} pure-Python additions in {calibration_loop_s() * 1e3:.0f} ms"
            f" (nominal {NOMINAL_CALIBRATION_S * 1e3:.0f} ms): slowdown x{machine_slowdown():.1f}")


def shared_file(relative: str) -> Path:
    """A file under ../shared/data, or skip the test with the reason printed."""
    path = SHARED_DATA / relative
    if not path.exists():
        pytest.skip(f"real capture not available: {path} (../shared/data is absent in a user's clone)")
    return path


@pytest.fixture
def shared_data() -> object:
    return shared_file


def _vcan_interfaces() -> list[str]:
    import socket

    if not hasattr(socket, "AF_CAN"):
        return []
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError:
        return []
    net = Path("/sys/class/net")
    return sorted(p.name for p in net.iterdir() if p.name.startswith("vcan")) if net.exists() else []


@pytest.fixture
def vcan_channel() -> str:
    """The name of a SocketCAN vcan interface that is up, or skip (the qemu VM test runs these for real)."""
    names = _vcan_interfaces()
    if not names:
        pytest.skip("no SocketCAN vcan interface on this kernel; tests/harness/test_socketcan_vm.py runs these "
                    "inside a qemu VM with a stock Debian kernel")
    return names[0]


@pytest.fixture
def vcan_interfaces() -> list[str]:
    """The SocketCAN vcan interfaces this kernel has up (empty: none)."""
    return _vcan_interfaces()


WaitUntil = Callable[..., Awaitable[float]]


async def _wait_until(predicate: Callable[[], bool], timeout_s: float = 10.0,
                      what: str | Callable[[], str] = "the condition", poll_s: float = 0.01) -> float:
    start = time.monotonic()
    while not predicate():
        if time.monotonic() - start > timeout_s:
            pytest.fail(f"{what() if callable(what) else what}: not within {timeout_s} s", pytrace=False)
        await asyncio.sleep(poll_s)
    return time.monotonic() - start


@pytest.fixture
def wait_until() -> WaitUntil:
    """`await wait_until(predicate, timeout_s, what)`: poll on the event loop until `predicate()`, in real time.

    Returns the seconds it took; fails the test after `timeout_s`, naming `what` (a string, or a function that
    describes the state at that moment). For waits on a ManualClock, see tests/sick/conftest.py.
    """
    return _wait_until
