"""config/imiev.dbc: layout as measured, confirmation status, and encode/decode with sign and scale pinned."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.obd2 import dbc
from drivers.obd2.broadcast import BroadcastDecoder, BroadcastEncoder
from drivers.obd2.crc import crc8_j1850
from drivers.obd2.dbc import DbcError, load_dbc, signal_confirmation
from drivers.obd2.state import GEAR_INVALID_RAW, GEAR_RAW, Gear

DB = load_dbc()
ENC = BroadcastEncoder(DB)


def decode(frame_id: int, data: bytes) -> dict[str, float]:
    sample = BroadcastDecoder(DB).feed(frame_id, data, 0)
    assert sample is not None
    return sample.signals


def test_frame_lengths_and_periods_are_as_measured() -> None:
    lengths = {m.frame_id: m.length for m in DB.messages}
    periods = {m.frame_id: m.cycle_time for m in DB.messages}
    assert lengths == {0x200: 8, 0x208: 8, 0x210: 7, 0x215: 8, 0x236: 8, 0x412: 8, 0x418: 7}
    assert periods == {0x200: 20, 0x208: 20, 0x210: 20, 0x215: 20, 0x236: 10, 0x412: 100, 0x418: 20}


def test_every_signal_has_a_confirmation_status_and_none_claims_a_moving_car() -> None:
    status = signal_confirmation(DB)
    assert set(status) == {s.name for m in DB.messages for s in m.signals}
    assert set(status.values()) <= {"parked", "unconfirmed"}
    assert status[dbc.STEERING_ANGLE] == "parked" and status[dbc.ODOMETER] == "parked"
    assert status[dbc.BRAKE] == "unconfirmed" and status[dbc.ACCELERATOR] == "unconfirmed"
    assert all(s.comment for m in DB.messages for s in m.signals), "every signal documents its decoding"


def test_gear_value_table_matches_the_code() -> None:
    choices = {int(k): str(v) for k, v in DB.get_message_by_frame_id(0x418).get_signal_by_name("Gear").choices.items()}
    assert choices == {**{raw: gear.value for gear, raw in GEAR_RAW.items()}, GEAR_INVALID_RAW: "INVALID"}


def test_the_crc_is_sae_j1850() -> None:
    assert crc8_j1850(b"123456789") == 0x4B  # the catalogued check value of CRC-8/SAE-J1850
    assert crc8_j1850(bytes.fromhex("10111000400000")) == 0x6F  # first 0x236 frame of the real capture


@pytest.mark.parametrize(("degrees", "raw"), [(8.5, 0x1011), (-8.5, 0x0FEF), (0.0, 0x1000), (-2048.0, 0x0000),
                                              (30719.5, 0xFFFF), (540.0, 0x1438), (-540.0, 0x0BC8)])
def test_steering_wheel_angle_sign_and_scale(degrees: float, raw: int) -> None:
    rate = -degrees / 2 if abs(degrees) <= 2048 else 100.0  # the rate has the angle's layout, opposite sign here
    data = ENC.encode(0x236, {dbc.STEERING_ANGLE: degrees, dbc.STEERING_RATE: rate}, counter=7)
    assert data[0] << 8 | data[1] == raw
    assert data[4] >> 4 == 7 and data[7] == crc8_j1850(data[:7])
    signals = decode(0x236, data)
    assert signals[dbc.STEERING_ANGLE] == degrees
    assert signals[dbc.STEERING_RATE] == pytest.approx(rate, abs=0.25)


@pytest.mark.parametrize(("kmh", "raw"),
                         [(0.0, 0), (50.0, 6400), (0.0078125, 1), (130.5, 16704), (511.9921875, 0xFFFF)])
def test_fine_speed_scale(kmh: float, raw: int) -> None:
    data = ENC.encode(0x215, {dbc.SPEED_FINE: kmh})
    assert data[0] << 8 | data[1] == raw
    assert decode(0x215, data)[dbc.SPEED_FINE] == kmh


@pytest.mark.parametrize(("kmh", "odometer"), [(0, 95059), (255, 0), (37, 0xFFFFFF)])
def test_coarse_speed_and_odometer(kmh: int, odometer: int) -> None:
    data = ENC.encode(0x412, {dbc.SPEED_COARSE: kmh, dbc.ODOMETER: odometer})
    assert data[1] == kmh and int.from_bytes(data[2:5], "big") == odometer
    assert decode(0x412, data) == {dbc.SPEED_COARSE: kmh, dbc.ODOMETER: odometer}


@pytest.mark.parametrize("gear", list(Gear))
def test_every_gear_round_trips(gear: Gear) -> None:
    data = ENC.encode(0x418, {dbc.GEAR: GEAR_RAW[gear]})
    assert len(data) == 7 and data[0] == GEAR_RAW[gear]
    assert Gear.from_raw(int(decode(0x418, data)[dbc.GEAR])) is gear


def test_pedals_and_wheel_rotation_offsets() -> None:
    brake = ENC.encode(0x208, {dbc.BRAKE: 0.0, "WheelRotationRearLeft": 0.0, "WheelRotationRearRight": 19.0})
    assert brake[2:4] == b"\x60\x00" and brake[4:6] == b"\xc0\x00"  # the capture's standstill values
    assert int.from_bytes(brake[6:8], "big") == 49152 + 361
    accelerator = ENC.encode(0x210, {dbc.ACCELERATOR: 40.0})
    assert len(accelerator) == 7 and accelerator[2] == 100


def test_a_dbc_without_a_needed_signal_is_refused(tmp_path) -> None:  # type: ignore[no-untyped-def]
    text = dbc.default_dbc_path().read_text().replace("SteeringWheelAngle", "SteeringAngleRenamed")
    path = tmp_path / "renamed.dbc"
    path.write_text(text)
    with pytest.raises(DbcError, match="SteeringWheelAngle"):
        load_dbc(path)
    with pytest.raises(DbcError, match="not found"):
        load_dbc(tmp_path / "missing.dbc")
    (tmp_path / "garbage.dbc").write_text("BO_ this is not a DBC\x00\x01")
    with pytest.raises(DbcError):
        load_dbc(tmp_path / "garbage.dbc")


@settings(max_examples=200, deadline=None)
@given(angle_half_deg=st.integers(0, 0xFFFF), rate_half_deg=st.integers(0, 0xFFFF), counter=st.integers(0, 15),
       kmh_raw=st.integers(0, 0xFFFF))
def test_encode_decode_round_trip(angle_half_deg: int, rate_half_deg: int, counter: int, kmh_raw: int) -> None:
    angle = angle_half_deg * 0.5 - 2048.0
    rate = rate_half_deg * 0.5 - 2048.0
    signals = decode(0x236, ENC.encode(0x236, {dbc.STEERING_ANGLE: angle, dbc.STEERING_RATE: rate}, counter=counter))
    got = (signals[dbc.STEERING_ANGLE], signals[dbc.STEERING_RATE], signals[dbc.STEERING_COUNTER])
    assert got == (angle, rate, counter)
    kmh = kmh_raw / 128.0
    assert math.isclose(decode(0x215, ENC.encode(0x215, {dbc.SPEED_FINE: kmh}))[dbc.SPEED_FINE], kmh)
