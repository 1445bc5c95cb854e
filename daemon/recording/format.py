"""The drive-log format, defined once: MCAP channels, schemas, message layouts and metadata names.

One MCAP file (or a set of rotated files) holds a drive (docs/recording.md):

| topic | message encoding | one message is |
|---|---|---|
| `/lidar/<sensor>/rx` | `atlascar2.tcp` | bytes of one TCP read from the sensor, as received (split anywhere) |
| `/lidar/<sensor>/tx` | `atlascar2.tcp` | bytes the host sent to the sensor (from captures; replay needs none) |
| `/can/<bus>` | `atlascar2.can` | one CAN frame: `<dIBB` interface time s, id, flags, DLC; then the data bytes |
| a Zenoh key (`atlascar2/decision`) | `json` | one JSON payload as published |

A message's `log_time` (and `publish_time`) is its receive time in ns on the recording's clock (metadata
`atlascar2.recording` says which: the daemon's monotonic clock, or a capture's wall clock); `sequence` is the
TCP connection number on lidar channels (a reconnect starts a new stream: framers restart). Lidar channels
carry the sensor's name, kind, protocol, host and port in their metadata, CAN channels the bus's interface
and channel. The effective configuration is the metadata record `atlascar2.config` (key `yaml`).
"""

from __future__ import annotations

import json
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple

import can

FORMAT_VERSION = "1"
PROFILE = "atlascar2"
"""The MCAP header's profile: these channels and layouts."""

LIDAR_ENCODING = "atlascar2.tcp"
CAN_ENCODING = "atlascar2.can"
JSON_ENCODING = "json"

CONFIG_METADATA = "atlascar2.config"
"""Metadata record with the effective configuration: `yaml` (the dump), `source` (its file, if any)."""
RECORDING_METADATA = "atlascar2.recording"
"""Metadata record about the recording: `format_version`, `clock`, `source`, `file_index`, `session`, ..."""
IMPORT_METADATA = "atlascar2.import"
"""Metadata record written by an importer: `input`, `importer`, `report` (JSON: counts, gaps, what was filled in)."""

Clock = Literal["monotonic", "wall", "relative"]
"""What log times count: the recorder's monotonic ns, a capture's UTC ns since the epoch, or ns from its start."""

Direction = Literal["rx", "tx"]


@dataclass(frozen=True)
class SchemaDef:
    name: str
    encoding: str
    data: bytes


LIDAR_SCHEMA = SchemaDef(
    "atlascar2.TcpBytes", "atlascar2.layout",
    b"The message data is bytes of one TCP stream exactly as read from the socket: telegrams may be split or "
    b"joined anywhere. The channel metadata names the sensor and its protocol (cola-a, cola-b, ldmrs); the "
    b"message sequence is the connection number.")
CAN_SCHEMA = SchemaDef(
    "atlascar2.CanFrame", "atlascar2.layout",
    b"Little-endian: float64 interface timestamp s, uint32 arbitration id, uint8 flags (1 extended, 2 remote, "
    b"4 error, 8 CAN FD, 16 bit-rate switch, 32 error-state indicator, 64 received), uint8 DLC, then the data "
    b"bytes (the rest of the message).")


# ------------------------------------------------------------------------------------------------ channels
@dataclass(frozen=True)
class LidarChannel:
    """One direction of one lidar's TCP stream."""

    sensor: str
    protocol: str | None = None
    """`cola-a`, `cola-b` or `ldmrs`; None where unknown (then decode detects it)."""
    kind: str | None = None
    """`lms1xx` or `ldmrs`."""
    host: str | None = None
    port: int | None = None
    direction: Direction = "rx"

    @property
    def topic(self) -> str:
        return lidar_topic(self.sensor, self.direction)

    def metadata(self) -> dict[str, str]:
        out = {"sensor": self.sensor, "direction": self.direction}
        for key, value in (("protocol", self.protocol), ("kind", self.kind), ("host", self.host),
                           ("port", self.port)):
            if value is not None:
                out[key] = str(value)
        return out

    @classmethod
    def from_metadata(cls, metadata: Mapping[str, str]) -> LidarChannel:
        port = metadata.get("port")
        direction = metadata.get("direction", "rx")
        return cls(metadata["sensor"], metadata.get("protocol"), metadata.get("kind"), metadata.get("host"),
                   int(port) if port and port.isdigit() else None, "tx" if direction == "tx" else "rx")


@dataclass(frozen=True)
class CanChannel:
    """One CAN bus."""

    bus: str
    interface: str | None = None
    channel: str | None = None

    @property
    def topic(self) -> str:
        return can_topic(self.bus)

    def metadata(self) -> dict[str, str]:
        out = {"bus": self.bus}
        if self.interface is not None:
            out["interface"] = self.interface
        if self.channel is not None:
            out["channel"] = self.channel
        return out

    @classmethod
    def from_metadata(cls, metadata: Mapping[str, str]) -> CanChannel:
        return cls(metadata["bus"], metadata.get("interface"), metadata.get("channel"))


def lidar_topic(sensor: str, direction: Direction = "rx") -> str:
    return f"/lidar/{sensor}/{direction}"


def can_topic(bus: str) -> str:
    return f"/can/{bus}"


def lidar_channels_from_config(config: Any) -> list[LidarChannel]:
    """The rx channel of every enabled sensor of an `AppConfig` (name, kind, protocol, host, port)."""
    return [LidarChannel(name, sensor.effective_protocol, sensor.kind, str(sensor.host), sensor.effective_port)
            for name, sensor in config.sensors.items() if sensor.enabled]


def can_channel_from_config(config: Any, bus: str | None = None) -> CanChannel:
    """The CAN channel of an `AppConfig`; the bus is named after its python-can channel unless given."""
    return CanChannel(bus or str(config.can.channel), str(config.can.interface), str(config.can.channel))


# ------------------------------------------------------------------------------------------------ messages
class LidarChunk(NamedTuple):
    """Bytes of a lidar's TCP stream with the time they were received."""

    sensor: str
    recv_ns: int
    data: bytes
    connection: int = 0
    direction: Direction = "rx"


class CanFrame(NamedTuple):
    """One CAN frame with its receive time; `message.timestamp` is the interface's own time stamp (s)."""

    bus: str
    recv_ns: int
    message: can.Message


class JsonRecord(NamedTuple):
    """One JSON payload published on a Zenoh key."""

    key: str
    recv_ns: int
    payload: bytes

    def value(self) -> Any:
        return json.loads(self.payload)


DriveLogMessage = LidarChunk | CanFrame | JsonRecord

_CAN_HEAD = struct.Struct("<dIBB")
CAN_EXTENDED, CAN_REMOTE, CAN_ERROR, CAN_FD, CAN_BRS, CAN_ESI, CAN_RX = 1, 2, 4, 8, 16, 32, 64


def encode_can(msg: can.Message) -> bytes:
    """The `atlascar2.can` layout of a python-can message."""
    flags = ((CAN_EXTENDED if msg.is_extended_id else 0) | (CAN_REMOTE if msg.is_remote_frame else 0)
             | (CAN_ERROR if msg.is_error_frame else 0) | (CAN_FD if msg.is_fd else 0)
             | (CAN_BRS if msg.bitrate_switch else 0) | (CAN_ESI if msg.error_state_indicator else 0)
             | (CAN_RX if msg.is_rx else 0))
    return _CAN_HEAD.pack(float(msg.timestamp or 0.0), msg.arbitration_id, flags, msg.dlc & 0xFF) + bytes(msg.data)


_FLAG_NAMES = ("is_extended_id", "is_remote_frame", "is_error_frame", "is_fd", "bitrate_switch",
               "error_state_indicator", "is_rx")
_FLAG_VALUES = tuple(tuple(bool(flags & bit) for bit in (CAN_EXTENDED, CAN_REMOTE, CAN_ERROR, CAN_FD, CAN_BRS,
                                                         CAN_ESI, CAN_RX)) for flags in range(256))
"""The message's flag attributes (in `_FLAG_NAMES` order) for each value of the flags byte."""
_SLOTS_SET = frozenset(("timestamp", "arbitration_id", "channel", "dlc", "data", *_FLAG_NAMES))
_DIRECT = frozenset(getattr(can.Message, "__slots__", ())) - {"__weakref__"} == _SLOTS_SET
"""Whether `decode_can` may fill a message's slots itself: python-can's `Message.__init__` (with check=False)
only stores its arguments, and this python-can's Message has exactly these slots. Replay decodes tens of
thousands of frames a second and the constructor's keyword handling is two thirds of the cost; a python-can
with other attributes takes the constructor."""


def decode_can(data: bytes, bus: str | None = None) -> can.Message:
    """A python-can message from the `atlascar2.can` layout; ValueError when the bytes do not fit it."""
    if len(data) < _CAN_HEAD_SIZE or len(data) > _CAN_HEAD_SIZE + 64:
        raise ValueError(f"a CAN frame record is {_CAN_HEAD_SIZE} to {_CAN_HEAD_SIZE + 64} bytes, not {len(data)}")
    timestamp, arbitration_id, flags, dlc = _unpack_can_head(data)
    if not _DIRECT:
        return can.Message(timestamp=timestamp, arbitration_id=arbitration_id, dlc=dlc, data=data[_CAN_HEAD_SIZE:],
                           channel=bus, check=False, **dict(zip(_FLAG_NAMES, _FLAG_VALUES[flags], strict=True)))
    msg = _new_message(can.Message)
    (msg.is_extended_id, msg.is_remote_frame, msg.is_error_frame, msg.is_fd, msg.bitrate_switch,
     msg.error_state_indicator, msg.is_rx) = _FLAG_VALUES[flags]
    msg.timestamp = timestamp
    msg.arbitration_id = arbitration_id
    msg.channel = bus
    msg.dlc = dlc
    msg.data = bytearray() if flags & CAN_REMOTE else bytearray(data[_CAN_HEAD_SIZE:])  # as Message.__init__
    return msg


_CAN_HEAD_SIZE = _CAN_HEAD.size
_unpack_can_head = _CAN_HEAD.unpack_from
_new_message = object.__new__


def json_bytes(payload: bytes | str | Mapping[str, Any] | list[Any]) -> bytes:
    """A JSON payload as bytes: bytes and str are taken as already-encoded JSON; objects are encoded compactly."""
    if isinstance(payload, bytes | bytearray | memoryview):
        return bytes(payload)
    if isinstance(payload, str):
        return payload.encode("utf-8")
    return json.dumps(payload, separators=(",", ":"), sort_keys=True).encode("utf-8")
