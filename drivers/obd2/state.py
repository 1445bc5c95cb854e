"""The vehicle state the planner reads: speed, steering-wheel and road-wheel angle, gear, each with its source
and receive time, and never a stale value.

`VehicleStateTracker` takes decoded broadcast samples and OBD-II answers (each with its monotonic receive time
from `daemon.core.clock`) and, on `snapshot(now_ns)`, returns an immutable `VehicleState` in which every field is a
`Reading`: a fresh value with its source and age, or `None` with the reason. Speed prefers the fine broadcast
(0x215), then OBD-II PID 0x0D, then the coarse broadcast (0x412).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from enum import Enum
from typing import Generic, TypeVar

from daemon.core.clock import NS_PER_S, ns_to_seconds
from daemon.core.config.schema import Freshness, Vehicle
from drivers.obd2 import dbc
from drivers.obd2.broadcast import BroadcastSample

T = TypeVar("T")
KMH = 1000.0 / 3600.0


class Source(str, Enum):
    BROADCAST = "broadcast"
    """A broadcast frame decoded with the DBC (0x215 fine speed, 0x236 steering, 0x418 gear)."""
    BROADCAST_COARSE = "broadcast_coarse"
    """The integer km/h of frame 0x412: the last resort for speed."""
    OBD = "obd"
    """An OBD-II service-01 answer."""


class Gear(str, Enum):
    """The selected gear (frame 0x418 D0). B and C are the i-MiEV's regenerative-braking drive modes."""

    P = "P"
    R = "R"
    N = "N"
    D = "D"
    B = "B"
    C = "C"

    @classmethod
    def from_raw(cls, raw: int) -> Gear | None:
        return _GEAR_CODES.get(raw)


GEAR_RAW: dict[Gear, int] = {Gear.P: 0x50, Gear.R: 0x52, Gear.N: 0x4E, Gear.D: 0x44, Gear.B: 0x83, Gear.C: 0x32}
_GEAR_CODES = {raw: gear for gear, raw in GEAR_RAW.items()}
GEAR_INVALID_RAW = 0xFF


@dataclass(frozen=True, slots=True)
class Reading(Generic[T]):
    """One field of the state: `value` with its `source`, receive time and age, or `None` and `reason`."""

    value: T | None
    source: Source | None = None
    recv_ns: int | None = None
    age_s: float | None = None
    reason: str | None = None

    @property
    def available(self) -> bool:
        return self.value is not None

    def as_dict(self) -> dict[str, object]:
        value: object = self.value.value if isinstance(self.value, Enum) else self.value
        return {"value": value, "source": self.source.value if self.source else None,
                "age_s": None if self.age_s is None else round(self.age_s, 6), "reason": self.reason}


@dataclass(frozen=True, slots=True)
class RawValues:
    """The last values as decoded, fresh or not, in the DBC's units: for `can-dump` and calibration."""

    steering_wheel_deg: float | None = None
    steering_wheel_rate_deg_s: float | None = None
    steering_counter: int | None = None
    speed_fine_kmh: float | None = None
    speed_coarse_kmh: float | None = None
    speed_obd_kmh: float | None = None
    odometer_km: int | None = None
    gear_code: int | None = None


@dataclass(frozen=True, slots=True)
class VehicleState:
    """Everything known about the car's motion at `time_ns` (monotonic). SI units: m/s and rad.

    `speed` is the magnitude (the broadcast and OBD speeds carry no sign): with gear R the car moves backwards.
    Angles are positive to the left; `steering_wheel_angle` is the hand wheel, `road_wheel_angle` the front
    wheels, through `Vehicle.steering_ratio` and `steering_wheel_offset`.
    """

    time_ns: int
    speed: Reading[float]
    steering_wheel_angle: Reading[float]
    road_wheel_angle: Reading[float]
    gear: Reading[Gear]
    raw: RawValues

    def as_dict(self) -> dict[str, object]:
        return {"time_ns": self.time_ns, "speed_mps": self.speed.as_dict(),
                "steering_wheel_angle_rad": self.steering_wheel_angle.as_dict(),
                "road_wheel_angle_rad": self.road_wheel_angle.as_dict(),
                "gear": self.gear.as_dict(), "raw": asdict(self.raw)}


_Last = tuple[object, int]
"""(value, receive time ns) of one input: a plain tuple, built on every frame (a NamedTuple costs many times
more to build)."""


_BROADCAST, _OBD, _COARSE = Source.BROADCAST, Source.OBD, Source.BROADCAST_COARSE
"""The sources, looked up once: an enum member's lookup costs a fifth of a microsecond (Python 3.11), and a
snapshot takes five."""
_USED_IDS = frozenset((dbc.SPEED_FINE_ID, dbc.STEERING_ID, dbc.GEAR_ID, dbc.SPEED_ODOMETER_ID))
"""The broadcast frames the state is made of (`on_signals` returns at once for the others)."""


class VehicleStateTracker:
    """Keeps the last value of each input; `snapshot(now_ns)` applies the freshness limits. A snapshot asked
    again at the same `now_ns` with no input in between is the same (immutable) object: a replay's cycle, health
    and dashboard often ask at one instant."""

    def __init__(self, vehicle: Vehicle, freshness: Freshness) -> None:
        self.vehicle = vehicle
        self.freshness = freshness
        self._speed_fine: _Last | None = None
        self._speed_coarse: _Last | None = None
        self._speed_obd: _Last | None = None
        self._steering: _Last | None = None
        self._gear: _Last | None = None
        self._raw: dict[str, object] = {}
        self._inputs = 0
        """Inputs taken so far: each input method counts one once it has changed what it changes."""
        self._kept: tuple[VehicleState, int, str] | None = None
        """The last snapshot, with `_inputs` and `obd_status` (quoted in a speed's reason) read as it began. A
        count the inputs raise last, read first, rather than a flag they clear: a frame taken by python-can's
        notifier thread (a bus without a descriptor) while the loop builds a snapshot never leaves that one
        kept as if it had seen the frame."""
        self.obd_status: str = "disabled"
        """Set by the OBD-II client (`ObdStatus.state`), quoted when OBD speed is missing."""

    # -- inputs
    def on_broadcast(self, sample: BroadcastSample) -> None:
        self.on_signals(sample.frame_id, sample.signals, sample.recv_ns)

    def on_signals(self, frame_id: int, signals: Mapping[str, float], recv_ns: int) -> None:
        """`on_broadcast` without a sample (the driver's listener: `BroadcastDecoder.signals`); `signals` is
        only read here, never kept."""
        if frame_id not in _USED_IDS:
            return
        raw = self._raw
        try:
            if frame_id == dbc.SPEED_FINE_ID:
                kmh = signals[dbc.SPEED_FINE]
                self._speed_fine = (kmh * KMH, recv_ns)
                raw["speed_fine_kmh"] = kmh
            elif frame_id == dbc.STEERING_ID:
                deg = signals[dbc.STEERING_ANGLE]
                self._steering = (math.radians(deg), recv_ns)
                raw["steering_wheel_deg"] = deg
                raw["steering_wheel_rate_deg_s"] = signals[dbc.STEERING_RATE]
                raw["steering_counter"] = int(signals[dbc.STEERING_COUNTER])
            elif frame_id == dbc.GEAR_ID:
                code = int(signals[dbc.GEAR])
                self._gear = (code, recv_ns)
                raw["gear_code"] = code
            elif frame_id == dbc.SPEED_ODOMETER_ID:
                kmh = signals[dbc.SPEED_COARSE]
                self._speed_coarse = (kmh * KMH, recv_ns)
                raw["speed_coarse_kmh"] = kmh
                raw["odometer_km"] = int(signals[dbc.ODOMETER])
        finally:
            self._inputs += 1  # last, even after a failure part way (see `_kept`)

    def on_obd_speed(self, speed_mps: float, recv_ns: int) -> None:
        self._speed_obd = (speed_mps, recv_ns)
        self._raw.update(speed_obd_kmh=round(speed_mps / KMH, 3))
        self._inputs += 1  # last (see `_kept`)

    # -- output
    def snapshot(self, now_ns: int) -> VehicleState:
        kept, inputs, obd_status = self._kept, self._inputs, self.obd_status
        if kept is not None and kept[0].time_ns == now_ns and kept[1] == inputs and kept[2] is obd_status:
            return kept[0]  # nothing came in since the last one, at this same instant: the same (immutable) state
        speed = self._speed(now_ns)
        steering = self._fresh(self._steering, now_ns, self.freshness.steering_s, _BROADCAST,
                               "steering-wheel angle (0x236)")
        if steering.value is not None:
            road = Reading(self.vehicle.road_wheel_from_steering_wheel(steering.value), steering.source,
                           steering.recv_ns, steering.age_s)
        else:
            road = Reading(None, reason=steering.reason)
        state = VehicleState(now_ns, speed, steering, road, self._gear_reading(now_ns),
                             RawValues(**self._raw))  # type: ignore[arg-type]  # the raw fields are typed per name
        self._kept = (state, inputs, obd_status)
        return state

    def _speed(self, now_ns: int) -> Reading[float]:
        limit = self.freshness.speed_s
        candidates = ((self._speed_fine, _BROADCAST), (self._speed_obd, _OBD), (self._speed_coarse, _COARSE))
        for last, source in candidates:
            if last is not None and (age := _age(last[1], now_ns, limit)) is not None:
                return Reading(last[0], source, last[1], age)  # type: ignore[arg-type]  # speeds are floats
        labels = ("broadcast fine speed (0x215)", f"OBD-II speed (PID 0x0D, OBD {self.obd_status})",
                  "broadcast coarse speed (0x412)")
        reasons = [self._fresh(last, now_ns, limit, source, label).reason
                   for (last, source), label in zip(candidates, labels, strict=True)]
        return Reading(None, reason="no fresh speed: " + "; ".join(r for r in reasons if r))

    def _gear_reading(self, now_ns: int) -> Reading[Gear]:
        last, limit = self._gear, self.freshness.gear_s
        age = None if last is None else _age(last[1], now_ns, limit)
        if last is None or age is None:
            return self._fresh(last, now_ns, limit, _BROADCAST, "gear (0x418)")
        code = int(last[0])  # type: ignore[call-overload]  # gear codes are stored as int
        gear = _GEAR_CODES.get(code)  # Gear.from_raw
        if gear is None:
            why = ("gear reads invalid (0xFF: key off)" if code == GEAR_INVALID_RAW
                   else f"unknown gear code 0x{code:02X}")
            return Reading(None, _BROADCAST, last[1], age, why)
        return Reading(gear, _BROADCAST, last[1], age)

    @staticmethod
    def _fresh(last: _Last | None, now_ns: int, limit_s: float, source: Source, label: str) -> Reading:
        if last is None:
            return Reading(None, reason=f"{label}: never received")
        age = _age(last[1], now_ns, limit_s)
        if age is None:
            return Reading(None, reason=f"{label}: {ns_to_seconds(now_ns - last[1]):.3f} s old "
                                        f"(limit {limit_s:g} s)")
        return Reading(last[0], source, last[1], age)


def _age(recv_ns: int, now_ns: int, limit_s: float) -> float | None:
    """The age in s of a value received at `recv_ns`, if within its freshness limit; None for a stale one."""
    age = (now_ns - recv_ns) / NS_PER_S  # ns_to_seconds, inlined: a snapshot takes up to five ages
    return None if age > limit_s else (age if age > 0.0 else 0.0)  # max(0.0, age), without the call
