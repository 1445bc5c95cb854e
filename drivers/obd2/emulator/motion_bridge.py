"""From a `MotionSample` (SI) to the DBC's signals (deg, km/h, %) of each broadcast frame."""

from __future__ import annotations

import math

from drivers.obd2 import dbc
from drivers.obd2.motion import MotionSample
from drivers.obd2.state import GEAR_RAW

KMH_PER_MPS = 3.6
WHEEL_ROTATION_PER_KMH = 1.0
"""The wheel-rotation unit is unconfirmed; the emulator sends the speed in km/h there, as a plausible stand-in."""


def signals_for(frame_id: int, sample: MotionSample, odometer_km: int) -> dict[str, float]:
    kmh = max(0.0, sample.speed_mps) * KMH_PER_MPS
    if frame_id == dbc.STEERING_ID:
        return {dbc.STEERING_ANGLE: _clamp(math.degrees(sample.steering_wheel_rad), -2048.0, 30719.5),
                dbc.STEERING_RATE: _clamp(math.degrees(sample.steering_wheel_rate_rad_s), -2048.0, 30719.5)}
    if frame_id == dbc.SPEED_FINE_ID:
        return {dbc.SPEED_FINE: min(kmh, 511.99)}
    if frame_id == dbc.SPEED_ODOMETER_ID:
        return {dbc.SPEED_COARSE: min(round(kmh), 255), dbc.ODOMETER: odometer_km}
    if frame_id == dbc.GEAR_ID:
        return {dbc.GEAR: GEAR_RAW[sample.gear]}
    if frame_id == dbc.ACCELERATOR_ID:
        return {dbc.ACCELERATOR: _clamp(sample.accelerator * 100.0, 0.0, 102.0)}
    if frame_id == dbc.BRAKE_ID:
        wheels = kmh * WHEEL_ROTATION_PER_KMH
        return {dbc.BRAKE: _clamp(sample.brake * 100.0, -3840.0, 6399.0),
                "WheelRotationRearLeft": wheels, "WheelRotationRearRight": wheels}
    if frame_id == dbc.WHEELS_FRONT_ID:
        wheels = kmh * WHEEL_ROTATION_PER_KMH
        return {"WheelRotationFrontLeft": wheels, "WheelRotationFrontRight": wheels}
    return {}


def _clamp(value: float, low: float, high: float) -> float:
    return min(high, max(low, value))
