"""Standard OBD-II service-01 PIDs (SAE J1979): number, name, answer length and decoding to SI units.

Values are SI inside the code: speeds m/s, distances m, times s, pressures Pa, rotational speeds rad/s,
ratios as fractions 0..1 (not percent); temperatures are degrees Celsius (the SI derived unit, not kelvin).
Bitmap PIDs (0x00, 0x20, ...) decode to the set of supported PID numbers.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from drivers.obd2.errors import ObdFrameError, UnknownPidError

KMH = 1000.0 / 3600.0
RPM = 2.0 * math.pi / 60.0

PidValue = float | int | frozenset[int]


@dataclass(frozen=True)
class Pid:
    number: int
    name: str
    length: int
    """Data bytes in the answer (after the PID byte)."""
    unit: str
    description: str
    decode: Callable[[bytes], PidValue]

    def value(self, data: bytes) -> PidValue:
        if len(data) != self.length:
            raise ObdFrameError(f"PID 0x{self.number:02X} ({self.name}) answer has {len(data)} data bytes, "
                                f"expected {self.length}: {data.hex()}")
        return self.decode(data)


def _u16(d: bytes) -> int:
    return d[0] << 8 | d[1]


def supported_pids(base: int) -> Callable[[bytes], frozenset[int]]:
    """The bitmap of PID `base`: bit 31 (MSB of the first byte) is PID base+1, bit 0 is PID base+32."""
    def decode(d: bytes) -> frozenset[int]:
        bits = int.from_bytes(d, "big")
        return frozenset(base + 32 - i for i in range(32) if bits >> i & 1)
    return decode


_TABLE: tuple[Pid, ...] = (
    Pid(0x00, "pids_supported_01_20", 4, "set", "PIDs 0x01..0x20 supported", supported_pids(0x00)),
    Pid(0x04, "engine_load", 1, "1", "calculated engine load, fraction", lambda d: d[0] / 255.0),
    Pid(0x05, "coolant_temperature", 1, "degC", "engine coolant temperature", lambda d: d[0] - 40.0),
    Pid(0x0B, "intake_manifold_pressure", 1, "Pa", "intake manifold absolute pressure", lambda d: d[0] * 1000.0),
    Pid(0x0C, "engine_speed", 2, "rad/s", "engine speed", lambda d: _u16(d) / 4.0 * RPM),
    Pid(0x0D, "vehicle_speed", 1, "m/s", "vehicle speed (1 km/h resolution)", lambda d: d[0] * KMH),
    Pid(0x0F, "intake_air_temperature", 1, "degC", "intake air temperature", lambda d: d[0] - 40.0),
    Pid(0x11, "throttle_position", 1, "1", "absolute throttle position, fraction", lambda d: d[0] / 255.0),
    Pid(0x1C, "obd_standard", 1, "enum", "OBD standard the vehicle conforms to", lambda d: d[0]),
    Pid(0x1F, "run_time", 2, "s", "time since engine start", lambda d: float(_u16(d))),
    Pid(0x20, "pids_supported_21_40", 4, "set", "PIDs 0x21..0x40 supported", supported_pids(0x20)),
    Pid(0x21, "distance_with_mil", 2, "m", "distance travelled with the malfunction lamp on",
        lambda d: _u16(d) * 1000.0),
    Pid(0x2F, "fuel_level", 1, "1", "fuel tank level, fraction", lambda d: d[0] / 255.0),
    Pid(0x31, "distance_since_codes_cleared", 2, "m", "distance since diagnostic codes were cleared",
        lambda d: _u16(d) * 1000.0),
    Pid(0x33, "barometric_pressure", 1, "Pa", "absolute barometric pressure", lambda d: d[0] * 1000.0),
    Pid(0x40, "pids_supported_41_60", 4, "set", "PIDs 0x41..0x60 supported", supported_pids(0x40)),
    Pid(0x42, "control_module_voltage", 2, "V", "control module voltage", lambda d: _u16(d) / 1000.0),
    Pid(0x46, "ambient_air_temperature", 1, "degC", "ambient air temperature", lambda d: d[0] - 40.0),
    Pid(0x51, "fuel_type", 1, "enum", "fuel type (0x08 = electric)", lambda d: d[0]),
    Pid(0x5B, "hybrid_battery_remaining", 1, "1", "hybrid/EV battery pack remaining life, fraction",
        lambda d: d[0] / 255.0),
    Pid(0x60, "pids_supported_61_80", 4, "set", "PIDs 0x61..0x80 supported", supported_pids(0x60)),
    Pid(0x80, "pids_supported_81_A0", 4, "set", "PIDs 0x81..0xA0 supported", supported_pids(0x80)),
    Pid(0xA0, "pids_supported_A1_C0", 4, "set", "PIDs 0xA1..0xC0 supported", supported_pids(0xA0)),
    Pid(0xA6, "odometer", 4, "m", "odometer", lambda d: int.from_bytes(d, "big") * 100.0),
    Pid(0xC0, "pids_supported_C1_E0", 4, "set", "PIDs 0xC1..0xE0 supported", supported_pids(0xC0)),
)

BY_NUMBER: dict[int, Pid] = {pid.number: pid for pid in _TABLE}
BY_NAME: dict[str, Pid] = {pid.name: pid for pid in _TABLE}
BITMAP_PIDS: tuple[int, ...] = (0x00, 0x20, 0x40, 0x60, 0x80, 0xA0, 0xC0)
VEHICLE_SPEED = BY_NAME["vehicle_speed"]


def all_pids() -> tuple[Pid, ...]:
    return _TABLE


def pid_by_name(name: str) -> Pid:
    try:
        return BY_NAME[name]
    except KeyError:
        known = ", ".join(sorted(n for n in BY_NAME if not n.startswith("pids_supported")))
        raise UnknownPidError(f"unknown service-01 PID name {name!r}; known: {known}") from None


def pid_by_number(number: int) -> Pid:
    try:
        return BY_NUMBER[number]
    except KeyError:
        raise UnknownPidError(f"PID 0x{number:02X} is not in the table of standard service-01 PIDs") from None
