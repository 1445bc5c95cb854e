"""Fixtures of the CAN / OBD-II tests: private virtual channels, the ECU emulator on one end, the driver's bus."""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager, contextmanager
from functools import partial

import can
import pytest
from cantools.database.can import Database

from daemon.core.config.schema import Can, Obd
from drivers.obd2.dbc import load_dbc
from drivers.obd2.emulator import EcuConfig, EcuEmulator
from drivers.obd2.motion import ConstantMotion, MotionSample, MotionSource
from drivers.obd2.state import Gear

_channels = itertools.count()


@pytest.fixture(scope="session")
def dbc() -> Database:
    """The car's DBC (config/imiev.dbc), loaded once."""
    return load_dbc()


@pytest.fixture
def new_channel() -> Callable[[], str]:
    """A maker of fresh python-can virtual channels, so tests never hear each other."""
    return lambda: f"obd2-test-{next(_channels)}"


def _motion(speed_kmh: float = 0.0, steering_deg: float = 0.0, gear: Gear = Gear.P) -> ConstantMotion:
    return ConstantMotion(MotionSample(speed_kmh / 3.6, math.radians(steering_deg), gear))


@pytest.fixture
def motion() -> Callable[..., ConstantMotion]:
    """`motion(speed_kmh, steering_deg, gear)`: a car holding that speed and steering-wheel angle."""
    return _motion


def _can_config(channel: str, **obd: object) -> Can:
    settings: dict[str, object] = {"timeout_s": 0.5, "poll_hz": 20.0, "probe_retry_s": 0.3}
    settings.update(obd)
    listen_only = bool(settings.pop("listen_only", False))
    return Can.model_validate({"interface": "virtual", "channel": channel, "listen_only": listen_only,
                               "obd": Obd.model_validate(settings).model_dump()})


@pytest.fixture
def can_config() -> Callable[..., Can]:
    """`can_config(channel, **obd)`: a `virtual` bus configuration with quick OBD-II timing (and `listen_only`)."""
    return _can_config


@contextmanager
def _emulated_car(db: Database, channel: str, *, ecus: Sequence[EcuConfig] = (EcuConfig(),),
                  broadcast: bool = True, source: MotionSource | None = None) -> Iterator[EcuEmulator]:
    bus = can.Bus(interface="virtual", channel=channel)
    emulator = EcuEmulator(bus, db, motion=source or _motion(), ecus=ecus, broadcast=broadcast)
    try:
        with emulator:
            yield emulator
    finally:
        bus.shutdown()


@pytest.fixture
def emulated_car(dbc: Database) -> Callable[..., AbstractContextManager[EcuEmulator]]:
    """`with emulated_car(channel, ecus=..., broadcast=..., source=...)`: the ECU emulator on `channel`."""
    return partial(_emulated_car, dbc)


@contextmanager
def _driver_bus(channel: str) -> Iterator[can.BusABC]:
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        yield bus
    finally:
        bus.shutdown()


@pytest.fixture
def driver_bus() -> Callable[[str], AbstractContextManager[can.BusABC]]:
    """`with driver_bus(channel) as bus`: the driver's end of a virtual channel."""
    return _driver_bus
