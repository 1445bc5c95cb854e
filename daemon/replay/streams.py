"""The scans in a drive log's lidar streams: the recorded bytes framed into the device's scan telegrams.

    for scan in recorded_scans(log, channel, start_ns=..., end_ns=...):
        scan.log_ns, scan.scan       # ScanTelegram (LMS1xx) or an LD-MRS scan body (0x2202), as recorded

Every read of the stream is fed to the device's own framer (the codecs the clients use); the framer starts
over whenever the TCP connection number changes (a reconnect), and a scan is stamped with the receive time of
the read that completed it. What is not a scan (start-up replies, error messages, objects) is left out: the
emulators answer the start-up themselves. Bad telegrams are skipped and counted, never fatal. Scans from bags
were re-encoded as device telegrams by the importer, so they come out of here like recorded ones.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any, NamedTuple

from daemon.recording.format import DriveLogMessage, LidarChannel, LidarChunk
from drivers.sick.decode_stream import detect_protocol
from drivers.sick.drain import decoded_frames
from drivers.sick.errors import ProtocolError
from drivers.sick.ldmrs.framing import DATA_TYPE_SCAN, LdmrsFramer
from drivers.sick.lms import telegrams as T
from drivers.sick.lms.framing import make_framer
from drivers.sick.lms.scan import LmsScan


class RecordedScan(NamedTuple):
    log_ns: int
    """Receive time of the read that completed the scan (the log's clock)."""
    scan: Any
    """`drivers.sick.lms.scan.ScanTelegram` for an LMS1xx, the scan body (bytes) for an LD-MRS."""


@dataclass
class StreamStats:
    scans: int = 0
    bad_telegrams: int = 0
    connections: int = 0


def kind_of(channel: LidarChannel, protocol: str | None) -> str | None:
    """`lms1xx` or `ldmrs` from the channel's metadata or the protocol its bytes show."""
    if channel.kind in ("lms1xx", "ldmrs"):
        return channel.kind
    if protocol is None:
        return None
    return "ldmrs" if protocol == "ldmrs" else "lms1xx"


class ScanFramer:
    """One sensor's recorded reads in, its scans out; `restart()` for a new connection."""

    def __init__(self, protocol: str) -> None:
        self.protocol = protocol
        self.stats = StreamStats()
        if protocol == "ldmrs":
            self._framer: Any = LdmrsFramer()
        elif protocol in ("cola-a", "cola-b"):
            self._framer = make_framer(protocol)  # type: ignore[arg-type]  # checked just above
        else:
            raise ValueError(f"unknown lidar protocol {protocol!r}: expected cola-a, cola-b or ldmrs")

    def restart(self) -> None:
        self.stats.connections += 1
        if self.protocol == "ldmrs":
            self._framer.clear()
        else:
            self._framer.reset()

    def feed(self, data: bytes) -> list[Any]:
        self._framer.feed(data)
        found = [message for _, message in decoded_frames(self._framer, self._decode, self._bad)]
        self.stats.scans += len(found)
        return found

    def _decode(self, frame: Any) -> Any:
        if self.protocol == "ldmrs":
            return frame.body if frame.data_type == DATA_TYPE_SCAN else None
        message = T.decode_telegram(frame.payload, self.protocol)  # type: ignore[arg-type]  # CoLa (checked)
        return message.telegram if isinstance(message, LmsScan) else None

    def _bad(self, exc: ProtocolError, frame: Any) -> None:
        self.stats.bad_telegrams += 1


def recorded_scans(messages: Iterable[DriveLogMessage], channel: LidarChannel,
                   stats: StreamStats | None = None) -> Iterator[RecordedScan]:
    """The scans of one sensor's rx chunks among `messages` (in receive order); the protocol from the channel
    or the bytes."""
    framer: ScanFramer | None = None
    connection: int | None = None
    protocol = channel.protocol
    for chunk in messages:
        if not isinstance(chunk, LidarChunk) or chunk.direction != "rx" or chunk.sensor != channel.sensor:
            continue
        if framer is None:
            protocol = protocol or detect_protocol(chunk.data)
            if protocol is None:
                continue  # not yet recognisable: the next read may begin a telegram
            framer = ScanFramer(protocol)
            if stats is not None:
                framer.stats = stats
        if chunk.connection != connection:
            connection = chunk.connection
            framer.restart()
        for scan in framer.feed(chunk.data):
            yield RecordedScan(chunk.recv_ns, scan)


@dataclass
class LdmrsFacts:
    """What an LD-MRS said about itself in a recorded start-up exchange (None: not recorded)."""

    beam_tilt_rad: float | None = None
    status: Any = None
    """`drivers.sick.ldmrs.messages.DeviceStatus` of its GetStatus reply."""


FACTS_SCAN_BYTES = 1 << 20
"""The start-up replies come before streaming: only the first MiB of a stream is searched for them."""


def recorded_ldmrs_facts(messages: Iterable[DriveLogMessage], channel: LidarChannel) -> LdmrsFacts:
    """The beam tilt (parameter 0x3302) and the device status from the replies in an LD-MRS's recorded rx
    stream, so that a HIL emulator tells the daemon what the recorded device told it (the daemon computes
    each point's elevation from the tilt). Bad frames are skipped; a stream without replies gives Nones."""
    from drivers.sick.ldmrs.framing import DATA_TYPE_REPLY
    from drivers.sick.ldmrs.messages import CMD_GET_PARAMETER, PARAM_BEAM_TILT, decode_reply, int16_value

    facts = LdmrsFacts()
    framer = LdmrsFramer()
    read = 0
    for chunk in messages:
        if not isinstance(chunk, LidarChunk) or chunk.direction != "rx" or chunk.sensor != channel.sensor:
            continue
        framer.feed(chunk.data)
        read += len(chunk.data)
        while True:
            try:
                frame = framer.next_frame()
            except ProtocolError:
                continue
            if frame is None:
                break
            if frame.data_type != DATA_TYPE_REPLY:
                continue
            try:
                reply = decode_reply(frame.body)
            except ProtocolError:
                continue
            if reply.command_id == CMD_GET_PARAMETER and reply.parameter == PARAM_BEAM_TILT and reply.value is not None:
                facts.beam_tilt_rad = int16_value(reply.value) * 1e-4
            elif reply.status is not None:
                facts.status = reply.status
        if read >= FACTS_SCAN_BYTES or (facts.beam_tilt_rad is not None and facts.status is not None):
            break
    return facts
