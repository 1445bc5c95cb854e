"""SICK LD-MRS binary protocol: sans-IO framer, decoders and encoders (no sockets here).

Public API (everything importable from this module):

Framing (`ldmrs_framing`)
    `LdmrsFramer()`          `.feed(bytes)`, `.next_frame() -> LdmrsFrame | None` (None = need more bytes;
                             raises `FramingError` on an absurd or cut-short frame, then resyncs on the next
                             call), `.frames_available()`, counters `frames`, `errors`, `garbage_bytes`.
    `LdmrsFrame`             `data_type`, `body`, `device_id`, `ntp` (header time), `previous_size`, `reserved`,
                             `.time_s`, `.header_dict()`, `.encode()`.
    `ntp_to_seconds`, `seconds_to_ntp`, `DATA_TYPE_*`.

Decoding
    `decode_message(frame, *, min_range_m=0.5, max_range_m=300.0, reject_damaged=False, beam_tilt_rad=0.0,
                   upside_down=False) -> LdmrsMessage`:
        0x2202 -> `LdmrsScan`, 0x2221 -> `LdmrsObjects`, 0x2030 -> `LdmrsErrorWarning`,
        0x2020 -> `LdmrsReply`, 0x2010 -> an `LdmrsCommand` subclass, anything else -> `LdmrsRaw`.
        Raises `DecodeError` for a body that breaks its own layout. Every message has `to_dict()`
        (JSON-serialisable) and `encode_body()`.
    `decode_scan(body, ...)` is the scan fast path (bytes -> numpy arrays: `range_m`, `angle_rad`, `valid`,
        `xyz_m` (N, 3) with `x`, `y`, `z` views, `layer`, `echo`, `flags`, plus `records` as on the wire);
        elevations follow the device's beam tilt and upside-down mode (`drivers.sick.ldmrs.scan`).
    `decode_stream(data) -> (messages, errors)`: a whole capture at once (used by tests and tools).

Encoding
    `encode_message(message, *, ntp=0, device_id=0) -> bytes`: a whole frame (header + body).
    Commands: `GetStatus()`, `GetParameter(p)`, `SetParameter(p, v)`, `StartMeasure()`, `StopMeasure()`,
    `SetNtpSeconds(s)`, `SetNtpFraction(f)`, `Reset()`, `SaveConfig()`, `ResetDefaults()`. Parameters:
    `PARAM_*` (`PARAMETER_NAMES`, `parameter_name(p)`); 2-byte signed ones travel as `int16_parameter(v)` and
    read back with `int16_value(v)`.
    Device side (emulator): `make_scan_body(...)`, `LdmrsErrorWarning(...)`, `LdmrsReply(...)`,
    `status_reply(DeviceStatus(...))`, `parameter_reply(p, v)`, `decode_command(body)`.

Errors: `drivers.sick.errors` (`FramingError`, `DecodeError`, both `ProtocolError`).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from drivers.sick.drain import decoded_frames
from drivers.sick.errors import DecodeError, FramingError, ProtocolError
from drivers.sick.ldmrs.framing import (
    DATA_TYPE_COMMAND,
    DATA_TYPE_ERROR,
    DATA_TYPE_NAMES,
    DATA_TYPE_OBJECTS,
    DATA_TYPE_REPLY,
    DATA_TYPE_SCAN,
    DATA_TYPE_SENSOR_INFO,
    DATA_TYPE_VEHICLE_STATE,
    HEADER_SIZE,
    MAGIC,
    MAX_BODY_SIZE,
    LdmrsFrame,
    LdmrsFramer,
    ntp_to_seconds,
    seconds_to_ntp,
)
from drivers.sick.ldmrs.messages import (
    CMD_GET_PARAMETER,
    CMD_GET_STATUS,
    CMD_RESET,
    CMD_SAVE_CONFIG,
    CMD_SET_NTP_FRACTION,
    CMD_SET_NTP_SECONDS,
    CMD_SET_PARAMETER,
    CMD_START_MEASURE,
    CMD_STOP_MEASURE,
    COMMAND_NAMES,
    FLEXRES_ERRORS,
    FLEXRES_MAX_SECTORS,
    MOUNTING_PARAMETERS,
    OUTPUT_ERRORS,
    OUTPUT_OBJECTS,
    OUTPUT_SCAN,
    PARAM_ANGULAR_RESOLUTION,
    PARAM_BEAM_TILT,
    PARAM_CONTOUR_POINT_DENSITY,
    PARAM_DATA_OUTPUT_FLAGS,
    PARAM_DETAILED_ERROR,
    PARAM_END_ANGLE,
    PARAM_FLEXRES_RESOLUTION,
    PARAM_FLEXRES_SECTORS,
    PARAM_FLEXRES_START_ANGLE,
    PARAM_GATEWAY,
    PARAM_IGNORE_NEAR_RANGE,
    PARAM_IP_ADDRESS,
    PARAM_MAX_PREDICTION_AGE,
    PARAM_MIN_OBJECT_AGE,
    PARAM_MOUNTING_PITCH,
    PARAM_MOUNTING_ROLL,
    PARAM_MOUNTING_X,
    PARAM_MOUNTING_Y,
    PARAM_MOUNTING_YAW,
    PARAM_MOUNTING_Z,
    PARAM_OPERATING_MINUTES,
    PARAM_RANGE_REDUCTION,
    PARAM_SCAN_FREQUENCY,
    PARAM_SENSITIVITY_CONTROL,
    PARAM_START_ANGLE,
    PARAM_SUBNET_MASK,
    PARAM_SYNC_ANGLE_OFFSET,
    PARAM_TCP_PORT,
    PARAM_TICKS_PER_ROTATION,
    PARAM_UPSIDE_DOWN,
    PARAMETER_NAMES,
    RESOLUTION_CONSTANT,
    RESOLUTION_FLEXRES,
    RESOLUTION_FOCUSED,
    RESOLUTION_NAMES,
    DeviceStatus,
    GetParameter,
    GetStatus,
    LdmrsCommand,
    LdmrsErrorWarning,
    LdmrsObject,
    LdmrsObjects,
    LdmrsRaw,
    LdmrsReply,
    Reset,
    ResetDefaults,
    SaveConfig,
    SetNtpFraction,
    SetNtpSeconds,
    SetParameter,
    StartMeasure,
    StopMeasure,
    UnknownCommand,
    data_output_flags,
    decode_command,
    decode_error_warning,
    decode_objects,
    decode_reply,
    int16_parameter,
    int16_value,
    parameter_name,
    parameter_reply,
    status_reply,
)
from drivers.sick.ldmrs.scan import (
    DEFAULT_MAX_RANGE_M,
    DEFAULT_MIN_RANGE_M,
    FLAG_CLUTTER,
    FLAG_DIRT,
    FLAG_GROUND,
    FLAG_TRANSPARENT,
    LAYER_ELEVATIONS,
    POINT_DTYPE,
    POINT_FLAGS_MASK,
    SCAN_FLAG_HORIZONTAL_OFFSET,
    SCAN_FLAG_MIRROR_REAR,
    TICKS_PER_ROTATION,
    LdmrsScan,
    decode_scan,
    make_scan_body,
)

LdmrsMessage = LdmrsScan | LdmrsObjects | LdmrsErrorWarning | LdmrsReply | LdmrsCommand | LdmrsRaw


def decode_message(frame: LdmrsFrame, *, min_range_m: float = DEFAULT_MIN_RANGE_M,
                   max_range_m: float = DEFAULT_MAX_RANGE_M, reject_damaged: bool = False, beam_tilt_rad: float = 0.0,
                   upside_down: bool = False) -> LdmrsMessage:
    """The typed message in a frame. Unknown data types come back as `LdmrsRaw`, never as an error."""
    data_type, body = frame.data_type, frame.body
    if data_type == DATA_TYPE_SCAN:
        return decode_scan(body, min_range_m=min_range_m, max_range_m=max_range_m, reject_damaged=reject_damaged,
                           beam_tilt_rad=beam_tilt_rad, upside_down=upside_down)
    if data_type == DATA_TYPE_ERROR:
        return decode_error_warning(body)
    if data_type == DATA_TYPE_REPLY:
        return decode_reply(body)
    if data_type == DATA_TYPE_OBJECTS:
        return decode_objects(body)
    if data_type == DATA_TYPE_COMMAND:
        return decode_command(body)
    return LdmrsRaw(data_type, bytes(body))


def encode_message(message: LdmrsMessage, *, ntp: int = 0, device_id: int = 0) -> bytes:
    """A whole frame for `message`: the header (data type from the message) and its body."""
    return LdmrsFrame(message.data_type, message.encode_body(), device_id=device_id, ntp=ntp).encode()


def decode_stream(data: bytes, **options: Any) -> tuple[list[tuple[LdmrsFrame, LdmrsMessage]], list[ProtocolError]]:
    """Frame and decode a whole byte string; returns the (frame, message) pairs and the errors met on the way."""
    framer = LdmrsFramer()
    framer.feed(data)
    errors: list[ProtocolError] = []
    decoded: Iterator[tuple[LdmrsFrame, LdmrsMessage]] = decoded_frames(
        framer, lambda frame: decode_message(frame, **options), lambda exc, frame: errors.append(exc))
    return list(decoded), errors


__all__ = [
    "CMD_GET_PARAMETER",
    "CMD_GET_STATUS",
    "CMD_RESET",
    "CMD_SAVE_CONFIG",
    "CMD_SET_NTP_FRACTION",
    "CMD_SET_NTP_SECONDS",
    "CMD_SET_PARAMETER",
    "CMD_START_MEASURE",
    "CMD_STOP_MEASURE",
    "COMMAND_NAMES",
    "DATA_TYPE_COMMAND",
    "DATA_TYPE_ERROR",
    "DATA_TYPE_NAMES",
    "DATA_TYPE_OBJECTS",
    "DATA_TYPE_REPLY",
    "DATA_TYPE_SCAN",
    "DATA_TYPE_SENSOR_INFO",
    "DATA_TYPE_VEHICLE_STATE",
    "DEFAULT_MAX_RANGE_M",
    "DEFAULT_MIN_RANGE_M",
    "FLAG_CLUTTER",
    "FLAG_DIRT",
    "FLAG_GROUND",
    "FLAG_TRANSPARENT",
    "FLEXRES_ERRORS",
    "FLEXRES_MAX_SECTORS",
    "HEADER_SIZE",
    "LAYER_ELEVATIONS",
    "MAGIC",
    "MAX_BODY_SIZE",
    "MOUNTING_PARAMETERS",
    "OUTPUT_ERRORS",
    "OUTPUT_OBJECTS",
    "OUTPUT_SCAN",
    "PARAMETER_NAMES",
    "PARAM_ANGULAR_RESOLUTION",
    "PARAM_BEAM_TILT",
    "PARAM_CONTOUR_POINT_DENSITY",
    "PARAM_DATA_OUTPUT_FLAGS",
    "PARAM_DETAILED_ERROR",
    "PARAM_END_ANGLE",
    "PARAM_FLEXRES_RESOLUTION",
    "PARAM_FLEXRES_SECTORS",
    "PARAM_FLEXRES_START_ANGLE",
    "PARAM_GATEWAY",
    "PARAM_IGNORE_NEAR_RANGE",
    "PARAM_IP_ADDRESS",
    "PARAM_MAX_PREDICTION_AGE",
    "PARAM_MIN_OBJECT_AGE",
    "PARAM_MOUNTING_PITCH",
    "PARAM_MOUNTING_ROLL",
    "PARAM_MOUNTING_X",
    "PARAM_MOUNTING_Y",
    "PARAM_MOUNTING_YAW",
    "PARAM_MOUNTING_Z",
    "PARAM_OPERATING_MINUTES",
    "PARAM_RANGE_REDUCTION",
    "PARAM_SCAN_FREQUENCY",
    "PARAM_SENSITIVITY_CONTROL",
    "PARAM_START_ANGLE",
    "PARAM_SUBNET_MASK",
    "PARAM_SYNC_ANGLE_OFFSET",
    "PARAM_TCP_PORT",
    "PARAM_TICKS_PER_ROTATION",
    "PARAM_UPSIDE_DOWN",
    "POINT_DTYPE",
    "POINT_FLAGS_MASK",
    "RESOLUTION_CONSTANT",
    "RESOLUTION_FLEXRES",
    "RESOLUTION_FOCUSED",
    "RESOLUTION_NAMES",
    "SCAN_FLAG_HORIZONTAL_OFFSET",
    "SCAN_FLAG_MIRROR_REAR",
    "TICKS_PER_ROTATION",
    "DecodeError",
    "DeviceStatus",
    "FramingError",
    "GetParameter",
    "GetStatus",
    "LdmrsCommand",
    "LdmrsErrorWarning",
    "LdmrsFrame",
    "LdmrsFramer",
    "LdmrsMessage",
    "LdmrsObject",
    "LdmrsObjects",
    "LdmrsRaw",
    "LdmrsReply",
    "LdmrsScan",
    "ProtocolError",
    "Reset",
    "ResetDefaults",
    "SaveConfig",
    "SetNtpFraction",
    "SetNtpSeconds",
    "SetParameter",
    "StartMeasure",
    "StopMeasure",
    "UnknownCommand",
    "data_output_flags",
    "decode_command",
    "decode_error_warning",
    "decode_message",
    "decode_objects",
    "decode_reply",
    "decode_scan",
    "decode_stream",
    "encode_message",
    "int16_parameter",
    "int16_value",
    "make_scan_body",
    "ntp_to_seconds",
    "parameter_name",
    "parameter_reply",
    "seconds_to_ntp",
    "status_reply",
]
