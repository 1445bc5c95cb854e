"""Sans-IO OBD-II codec (ISO 15765-4 on 11-bit CAN): requests, single-frame answers, negative responses.

Frame level: `decode_frame()` turns one received frame on 0x7E8..0x7EF into a `SingleFrame` (payload here),
a `FirstFrame` (a multi-frame answer that can-isotp reassembles), or `OtherIsoTpFrame`. Payload level:
`parse_payload()` turns an ISO-TP payload into a `PositiveResponse` or `NegativeResponse`. The encoders serve
the client (requests) and the emulator (answers). No bus, no time; every bad input raises `ObdFrameError`.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import can

from drivers.obd2.errors import ObdFrameError
from drivers.obd2.guard import (
    FUNCTIONAL_REQUEST_ID,
    MAX_PIDS_PER_REQUEST,
    PHYSICAL_REQUEST_IDS,
    RESPONSE_ID_OFFSET,
    RESPONSE_IDS,
)
from drivers.obd2.pids import BY_NUMBER, PidValue

SINGLE_FRAME, FIRST_FRAME, CONSECUTIVE_FRAME, FLOW_CONTROL = 0, 1, 2, 3
POSITIVE_OFFSET = 0x40
NEGATIVE_RESPONSE = 0x7F
RESPONSE_PENDING = 0x78
PADDING = 0x00
FRAME_LENGTH = 8

NRC_NAMES: dict[int, str] = {
    0x10: "general reject",
    0x11: "service not supported",
    0x12: "sub-function not supported / invalid format",
    0x13: "incorrect message length or invalid format",
    0x21: "busy, repeat request",
    0x22: "conditions not correct",
    0x31: "request out of range",
    0x78: "response pending",
}


def ecu_name(response_id: int) -> str:
    return f"0x{response_id:03X}"


def request_id_of(response_id: int) -> int:
    """The physical request id an ECU listens on, from the id it answers on (0x7E8 -> 0x7E0)."""
    return response_id - RESPONSE_ID_OFFSET


# ---------------------------------------------------------------------------------------------- requests
@dataclass(frozen=True, slots=True)
class ObdRequest:
    service: int
    pids: tuple[int, ...]
    arbitration_id: int = FUNCTIONAL_REQUEST_ID

    @property
    def is_functional(self) -> bool:
        return self.arbitration_id == FUNCTIONAL_REQUEST_ID


def encode_request(request: ObdRequest, padding: int = PADDING) -> can.Message:
    """The single frame of a service request with up to six PIDs, padded to 8 bytes."""
    if not 1 <= len(request.pids) <= MAX_PIDS_PER_REQUEST:
        raise ValueError(f"a request carries 1..{MAX_PIDS_PER_REQUEST} PIDs, got {len(request.pids)}")
    if request.arbitration_id != FUNCTIONAL_REQUEST_ID and request.arbitration_id not in PHYSICAL_REQUEST_IDS:
        raise ValueError(f"request id 0x{request.arbitration_id:03X} is neither 0x7DF nor 0x7E0..0x7E7")
    if not all(0 <= p <= 0xFF for p in request.pids) or not 0 <= request.service <= 0xFF:
        raise ValueError("service and PIDs are single bytes")
    body = bytes([request.service, *request.pids])
    data = bytes([len(body)]) + body
    return can.Message(arbitration_id=request.arbitration_id, is_extended_id=False,
                       data=data.ljust(FRAME_LENGTH, bytes([padding])))


def parse_request(arbitration_id: int, data: bytes | bytearray) -> ObdRequest:
    """A request frame as the emulator receives it."""
    if arbitration_id != FUNCTIONAL_REQUEST_ID and arbitration_id not in PHYSICAL_REQUEST_IDS:
        raise ObdFrameError(f"0x{arbitration_id:03X} is not an OBD-II request id")
    if not data or data[0] >> 4 != SINGLE_FRAME:
        raise ObdFrameError(f"request on 0x{arbitration_id:03X} is not an ISO-TP single frame: {bytes(data).hex()}")
    length = data[0] & 0x0F
    if not 1 <= length <= len(data) - 1:
        raise ObdFrameError(f"request on 0x{arbitration_id:03X}: PCI length {length} does not fit "
                            f"{len(data)} bytes: {bytes(data).hex()}")
    body = bytes(data[1:1 + length])
    return ObdRequest(service=body[0], pids=tuple(body[1:]), arbitration_id=arbitration_id)


# -------------------------------------------------------------------------------------------- ISO-TP frames
@dataclass(frozen=True, slots=True)
class SingleFrame:
    ecu: int
    payload: bytes


@dataclass(frozen=True, slots=True)
class FirstFrame:
    ecu: int
    total_length: int


@dataclass(frozen=True, slots=True)
class OtherIsoTpFrame:
    """A consecutive frame or a flow control frame: can-isotp's business, not the codec's."""

    ecu: int
    kind: int


IsoTpFrame = SingleFrame | FirstFrame | OtherIsoTpFrame


def decode_frame(arbitration_id: int, data: bytes | bytearray) -> IsoTpFrame:
    """Classify one frame an ECU sent on 0x7E8..0x7EF."""
    if arbitration_id not in RESPONSE_IDS:
        raise ObdFrameError(f"0x{arbitration_id:03X} is not an OBD-II response id (0x7E8..0x7EF)")
    raw = bytes(data)
    if not raw:
        raise ObdFrameError(f"empty frame on {ecu_name(arbitration_id)}")
    kind, low = raw[0] >> 4, raw[0] & 0x0F
    if kind == SINGLE_FRAME:
        if not 1 <= low <= len(raw) - 1:
            raise ObdFrameError(f"single frame on {ecu_name(arbitration_id)}: PCI length {low} does not fit "
                                f"{len(raw)} bytes: {raw.hex()}")
        return SingleFrame(arbitration_id, raw[1:1 + low])
    if kind == FIRST_FRAME:
        if len(raw) != FRAME_LENGTH:
            raise ObdFrameError(f"first frame on {ecu_name(arbitration_id)} has {len(raw)} bytes, not 8: {raw.hex()}")
        total = low << 8 | raw[1]
        if total < FRAME_LENGTH:
            raise ObdFrameError(f"first frame on {ecu_name(arbitration_id)} announces {total} bytes "
                                f"(a multi-frame payload is at least 8): {raw.hex()}")
        return FirstFrame(arbitration_id, total)
    if kind in (CONSECUTIVE_FRAME, FLOW_CONTROL):
        return OtherIsoTpFrame(arbitration_id, kind)
    raise ObdFrameError(f"frame on {ecu_name(arbitration_id)} has an invalid ISO-TP PCI type {kind}: {raw.hex()}")


def single_frame(arbitration_id: int, payload: bytes, padding: int = PADDING) -> can.Message:
    if not 1 <= len(payload) <= 7:
        raise ValueError(f"a single frame carries 1..7 bytes, got {len(payload)}")
    data = (bytes([len(payload)]) + payload).ljust(FRAME_LENGTH, bytes([padding]))
    return can.Message(arbitration_id=arbitration_id, is_extended_id=False, data=data)


def segment(payload: bytes, padding: int = PADDING) -> tuple[bytes, list[bytes]]:
    """A multi-frame payload as its first frame and consecutive frames (sequence numbers 1, 2, .. 15, 0, ..)."""
    if not FRAME_LENGTH <= len(payload) <= 0xFFF:
        raise ValueError(f"a multi-frame payload has 8..4095 bytes, got {len(payload)}")
    first = bytes([0x10 | len(payload) >> 8, len(payload) & 0xFF]) + payload[:6]
    rest = payload[6:]
    frames = []
    for index in range(0, len(rest), 7):
        sequence = (index // 7 + 1) & 0x0F
        frames.append((bytes([0x20 | sequence]) + rest[index:index + 7]).ljust(FRAME_LENGTH, bytes([padding])))
    return first, frames


# ------------------------------------------------------------------------------------------------ payloads
@dataclass(frozen=True, slots=True)
class PositiveResponse:
    ecu: int
    service: int
    data: dict[int, bytes]
    """Answer bytes by PID, in the order the ECU sent them."""

    def value(self, pid: int) -> PidValue:
        """The decoded value of `pid`; ObdFrameError when the answer lacks it or its meaning is not known."""
        known = BY_NUMBER.get(pid)
        if known is None or pid not in self.data:
            what = "is not in this answer" if pid not in self.data else "is not a PID whose value is known"
            raise ObdFrameError(f"PID 0x{pid:02X} from {ecu_name(self.ecu)} {what}")
        return known.value(self.data[pid])


@dataclass(frozen=True, slots=True)
class NegativeResponse:
    ecu: int
    service: int
    code: int

    @property
    def pending(self) -> bool:
        return self.code == RESPONSE_PENDING

    @property
    def reason(self) -> str:
        return NRC_NAMES.get(self.code, "unknown code")

    def __str__(self) -> str:
        return (f"ECU {ecu_name(self.ecu)} refused service 0x{self.service:02X}: "
                f"0x{self.code:02X} ({self.reason})")


Response = PositiveResponse | NegativeResponse


def parse_payload(ecu: int, payload: bytes) -> Response:
    """An ISO-TP payload from ECU `ecu` (its response id) as a positive or negative response."""
    if not payload:
        raise ObdFrameError(f"empty payload from {ecu_name(ecu)}")
    first = payload[0]
    if first == NEGATIVE_RESPONSE:
        if len(payload) < 3:
            raise ObdFrameError(f"negative response from {ecu_name(ecu)} is {len(payload)} bytes, not 3: "
                                f"{payload.hex()}")
        return NegativeResponse(ecu, payload[1], payload[2])
    if first < POSITIVE_OFFSET:
        raise ObdFrameError(f"payload from {ecu_name(ecu)} is not a response (byte 0x{first:02X}): {payload.hex()}")
    service = first - POSITIVE_OFFSET
    if service != 0x01:
        raise ObdFrameError(f"answer from {ecu_name(ecu)} for service 0x{service:02X}, which is never requested")
    return PositiveResponse(ecu, service, _split_service01(ecu, payload[1:]))


def _split_service01(ecu: int, body: bytes) -> dict[int, bytes]:
    """PID, data, PID, data ... using the table's lengths; an unknown PID may only come last."""
    if not body:
        raise ObdFrameError(f"service-01 answer from {ecu_name(ecu)} carries no PID")
    result: dict[int, bytes] = {}
    index = 0
    while index < len(body):
        pid = body[index]
        known = BY_NUMBER.get(pid)
        if known is None:
            if result:
                raise ObdFrameError(f"service-01 answer from {ecu_name(ecu)}: unknown PID 0x{pid:02X} after "
                                    f"others, its length cannot be known: {body.hex()}")
            result[pid] = body[index + 1:]
            break
        end = index + 1 + known.length
        if end > len(body):
            raise ObdFrameError(f"service-01 answer from {ecu_name(ecu)}: PID 0x{pid:02X} ({known.name}) needs "
                                f"{known.length} data bytes, {len(body) - index - 1} left: {body.hex()}")
        result[pid] = body[index + 1:end]
        index = end
    return result


def encode_positive(service: int, data: Iterable[tuple[int, bytes]]) -> bytes:
    return bytes([service + POSITIVE_OFFSET]) + b"".join(bytes([pid]) + value for pid, value in data)


def encode_negative(service: int, code: int) -> bytes:
    return bytes([NEGATIVE_RESPONSE, service, code])


def encode_bitmap(base: int, supported: Sequence[int] | frozenset[int]) -> bytes:
    """The 4-byte answer of bitmap PID `base` for the PIDs in `supported` (base+1 .. base+32)."""
    bits = 0
    for pid in supported:
        if base < pid <= base + 32:
            bits |= 1 << (base + 32 - pid)
    return bits.to_bytes(4, "big")
