"""Read drive logs: every message of one or more files (rotated sets) in receive-time order, damage reported.

    log = DriveLog.open(["drive.mcap", "drive_001.mcap"])     # or a directory of .mcap files
    for message in log.messages():                           # LidarChunk | CanFrame | JsonRecord, in time order
        ...
    log.damage          # [DriveLogDamaged(path, offset, reason)]: where a file is cut short or corrupt
    log.config_yaml     # the effective configuration recorded with it
    log.records()       # (ChannelInfo, mcap Message) in time order, any encoding (a ROS 2 bag's MCAP storage)

A finished file is read through its summary (chunk index). A file without one (the recorder was killed, the
power went) is scanned record by record from the start; the scan stops at the first record that is cut short
or corrupt (CRC, compression, an impossible length or opcode), and every chunk before it is read as usual: a
crash costs the chunk that was being filled, nothing else. `DriveLog.open(..., strict=True)` raises that
`DriveLogDamaged` instead; a file that is not MCAP at all raises `NotADriveLog` either way.
"""

from __future__ import annotations

import bisect
import functools
import heapq
import io
import operator
import os
import struct
import zlib
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import lz4.frame
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    Footer,
    Header,
    McapRecord,
    Message,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
)
from mcap.stream_reader import StreamReader, breakup_chunk

from daemon.recording.errors import DriveLogDamaged, NotADriveLog
from daemon.recording.format import (
    CAN_ENCODING,
    CONFIG_METADATA,
    JSON_ENCODING,
    LIDAR_ENCODING,
    RECORDING_METADATA,
    CanChannel,
    CanFrame,
    Direction,
    DriveLogMessage,
    JsonRecord,
    LidarChannel,
    LidarChunk,
    decode_can,
)

MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEAD = struct.Struct("<BQ")
_FOOTER_SIZE = 9 + 20
MAX_RECORD_BYTES = 1 << 30
"""A record longer than this is taken as damage, not allocated (the writer's chunks are a few MiB)."""
_VALID_OPCODES = frozenset(int(op) for op in Opcode)
_KINDS = {LIDAR_ENCODING: "lidar", CAN_ENCODING: "can", JSON_ENCODING: "json"}

_Row = tuple[int, int, int, int, bytes]
"""A message record of a chunk as the reader keeps it: channel id, sequence, log time, publish time, data (the
fields of mcap's `Message`, without building one for each of tens of thousands of messages a second)."""
_new_tuple = tuple.__new__


@dataclass(frozen=True)
class ChannelInfo:
    """A channel of one file, with what it carries parsed from its topic and metadata."""

    id: int
    topic: str
    encoding: str
    metadata: dict[str, str]
    schema_id: int = 0

    @property
    def kind(self) -> str:
        """`lidar`, `can`, `json` or `other` (a channel this version does not know: skipped)."""
        return _KINDS.get(self.encoding, "other")

    @functools.cached_property
    def decode(self) -> Callable[[_Row], DriveLogMessage | None]:
        """The drive-log message of one of this channel's rows: None for a channel this version does not know
        (or whose metadata lacks its sensor or bus); ValueError where the bytes do not fit the layout."""
        kind, metadata = self.kind, self.metadata
        if kind == "lidar" and "sensor" in metadata:
            sensor = metadata["sensor"]
            direction: Direction = "tx" if metadata.get("direction") == "tx" else "rx"
            return lambda row: LidarChunk(sensor, row[2], row[4], row[1], direction)
        if kind == "can" and "bus" in metadata:
            bus = metadata["bus"]
            # tuple.__new__, as NamedTuple's own `_make`: its generated __new__ is a third of a CAN row's cost
            return lambda row: _new_tuple(CanFrame, (bus, row[2], decode_can(row[4], bus)))
        if kind == "json":
            topic = self.topic
            return lambda row: JsonRecord(topic, row[2], row[4])
        return lambda row: None

    def lidar(self) -> LidarChannel:
        return LidarChannel.from_metadata(self.metadata)

    def can(self) -> CanChannel:
        return CanChannel.from_metadata(self.metadata)


@dataclass(frozen=True)
class ChunkRef:
    offset: int
    length: int
    """Bytes of the chunk record after its 9-byte opcode and length."""
    start_ns: int
    end_ns: int
    messages: int | None = None


@dataclass
class LogFile:
    """One MCAP file: what it holds and whether it is whole."""

    path: Path
    size: int
    profile: str = ""
    library: str = ""
    complete: bool = False
    """True when the file has its summary and footer: the recording finished it."""
    channels: dict[int, ChannelInfo] = field(default_factory=dict)
    schemas: dict[int, Schema] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    chunks: list[ChunkRef] = field(default_factory=list)
    message_counts: Counter[int] = field(default_factory=Counter)
    """Messages per channel id."""
    damage: DriveLogDamaged | None = None

    @property
    def message_count(self) -> int:
        return sum(self.message_counts.values())

    @property
    def start_ns(self) -> int | None:
        return min((c.start_ns for c in self.chunks), default=None)

    @property
    def end_ns(self) -> int | None:
        return max((c.end_ns for c in self.chunks), default=None)


def expand_inputs(inputs: Iterable[str | Path]) -> list[Path]:
    """Files as given; a directory stands for its `*.mcap` files in name order."""
    out: list[Path] = []
    for item in inputs:
        path = Path(item)
        out.extend(sorted(path.glob("*.mcap")) if path.is_dir() else [path])
    return out


class DriveLog:
    """One or more drive-log files read as one, in receive-time order."""

    def __init__(self, files: list[LogFile]) -> None:
        self.files = files
        self.damage: list[DriveLogDamaged] = [f.damage for f in files if f.damage is not None]
        self.bad_records = 0
        """Messages skipped because their bytes do not fit their channel's layout."""

    @classmethod
    def open(cls, inputs: str | Path | Iterable[str | Path], *, strict: bool = False) -> DriveLog:
        """Scan every file (see the module docstring). Raises `NotADriveLog`, `FileNotFoundError`, and with
        `strict` the first `DriveLogDamaged`."""
        paths = expand_inputs([inputs] if isinstance(inputs, str | Path) else inputs)
        if not paths:
            raise FileNotFoundError(f"no drive log in {inputs}")
        files = [scan_file(path) for path in paths]
        log = cls(files)
        if strict and log.damage:
            raise log.damage[0]
        return log

    # ---------------------------------------------------------------------------------------- contents
    @property
    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records by name (the first file's where files differ)."""
        out: dict[str, dict[str, str]] = {}
        for f in reversed(self.files):
            out.update(f.metadata)
        return out

    @property
    def config_yaml(self) -> str | None:
        record = self.metadata.get(CONFIG_METADATA)
        return record.get("yaml") if record else None

    @property
    def recording(self) -> dict[str, str]:
        return self.metadata.get(RECORDING_METADATA, {})

    def channels(self) -> dict[str, ChannelInfo]:
        """Every channel by topic, over all files."""
        out: dict[str, ChannelInfo] = {}
        for f in self.files:
            for info in f.channels.values():
                out.setdefault(info.topic, info)
        return out

    def lidars(self) -> dict[str, LidarChannel]:
        """The rx lidar channels by sensor name."""
        out = {}
        for info in self.channels().values():
            if info.kind == "lidar":
                channel = info.lidar()
                if channel.direction == "rx":
                    out[channel.sensor] = channel
        return out

    def message_counts(self) -> Counter[str]:
        """Messages per topic."""
        counts: Counter[str] = Counter()
        for f in self.files:
            for channel_id, n in f.message_counts.items():
                info = f.channels.get(channel_id)
                counts[info.topic if info else f"<channel {channel_id}>"] += n
        return counts

    @property
    def start_ns(self) -> int | None:
        return min((t for f in self.files if (t := f.start_ns) is not None), default=None)

    @property
    def end_ns(self) -> int | None:
        return max((t for f in self.files if (t := f.end_ns) is not None), default=None)

    def raise_for_damage(self) -> None:
        if self.damage:
            raise self.damage[0]

    # ---------------------------------------------------------------------------------------- messages
    def messages(self, *, start_ns: int | None = None, end_ns: int | None = None,
                 topics: Iterable[str] | None = None) -> Iterator[DriveLogMessage]:
        """Every readable message with `start_ns <= recv_ns < end_ns` (and on `topics`), in receive-time order;
        ties keep file and chunk order. A chunk that turns out unreadable is skipped and added to `damage`."""
        for info, row in self._rows(start_ns, end_ns, topics):
            try:
                message = info.decode(row)
            except ValueError:
                message = None
            if message is None:
                self.bad_records += 1
            else:
                yield message

    def records(self, *, start_ns: int | None = None, end_ns: int | None = None,
                topics: Iterable[str] | None = None) -> Iterator[tuple[ChannelInfo, Message]]:
        """The raw MCAP messages with their channels, in log-time order, whatever their encoding (for MCAP
        files that are not drive logs, such as a ROS 2 bag's storage)."""
        for info, (channel_id, sequence, log_time, publish_time, data) in self._rows(start_ns, end_ns, topics):
            yield info, Message(channel_id=channel_id, sequence=sequence, log_time=log_time,
                                publish_time=publish_time, data=data)

    def _rows(self, start_ns: int | None, end_ns: int | None,
              topics: Iterable[str] | None) -> Iterator[tuple[ChannelInfo, _Row]]:
        """The message rows of the wanted topics and times, merged over chunks and files in log-time order."""
        wanted = set(topics) if topics is not None else None
        refs = sorted(((c.start_ns, i, c) for i, f in enumerate(self.files) for c in f.chunks
                       if (end_ns is None or c.start_ns < end_ns) and (start_ns is None or c.end_ns >= start_ns)),
                      key=lambda item: (item[0], item[1], item[2].offset))
        heap: list[tuple[int, int, int, int, ChannelInfo, _Row]] = []
        streams: dict[int, IO[bytes]] = {}
        try:
            for number, (chunk_start, index, ref) in enumerate(refs):
                while heap and heap[0][0] < chunk_start:
                    item = heapq.heappop(heap)
                    yield item[4], item[5]
                if index not in streams:
                    streams[index] = open(self.files[index].path, "rb")  # noqa: SIM115  # closed below
                items = self._chunk_items(index, streams[index], ref, start_ns, end_ns, wanted)
                if heap:
                    for item in items:
                        heapq.heappush(heap, item)
                    continue
                # Nothing waits: this chunk's messages before the next chunk's start go out in order without the
                # heap (a stable sort keeps the chunk's order for equal times); the rest wait for that chunk.
                items.sort(key=_LOG_TIME)
                cut = len(items) if number + 1 == len(refs) else bisect.bisect_left(
                    items, refs[number + 1][0], key=_LOG_TIME)
                for item in items[:cut]:
                    yield item[4], item[5]
                for item in items[cut:]:
                    heapq.heappush(heap, item)
            while heap:
                item = heapq.heappop(heap)
                yield item[4], item[5]
        finally:
            for stream in streams.values():
                stream.close()

    def _chunk_items(self, index: int, stream: IO[bytes], ref: ChunkRef, start_ns: int | None, end_ns: int | None,
                     wanted: set[str] | None) -> list[tuple[int, int, int, int, ChannelInfo, _Row]]:
        """One chunk's wanted messages as merge items: (log time, file, chunk offset, position, channel, row)."""
        log_file = self.files[index]
        try:
            stream.seek(ref.offset)
            head = stream.read(9)
            content = stream.read(ref.length)
            if len(head) != 9 or len(content) != ref.length or head[0] != Opcode.CHUNK:
                raise ValueError("the chunk is not where the index says")
            records = _chunk_messages(Chunk.read(ReadDataStream(io.BytesIO(content))))
        except Exception as exc:  # mcap and the decompressors raise what they meet
            damage = DriveLogDamaged(log_file.path, ref.offset, f"unreadable chunk: {_describe(exc)}")
            self.damage.append(damage)
            return []
        channels, offset = log_file.channels, ref.offset
        low = -1 if start_ns is None else start_ns
        items = []
        for position, record in enumerate(records):
            if type(record) is not tuple:
                if isinstance(record, Channel) and record.id not in channels:
                    channels[record.id] = _channel_info(record)
                elif isinstance(record, Schema):
                    log_file.schemas.setdefault(record.id, record)
                continue
            info = channels.get(record[0])
            if info is None:
                self.bad_records += 1
                continue
            log_time = record[2]
            if log_time >= low and (end_ns is None or log_time < end_ns) and (wanted is None or info.topic in wanted):
                items.append((log_time, index, offset, position, info, record))
        return items


_MESSAGE_HEAD = struct.Struct("<HIQQ")
_MESSAGE_RECORD = struct.Struct("<BQHIQQ")
"""A message record's opcode and length, then its channel id, sequence, log and publish times."""
_LOG_TIME = operator.itemgetter(0)


def _chunk_messages(chunk: Chunk) -> list[McapRecord | _Row]:
    """A chunk's records, as mcap's `breakup_chunk(validate_crc=True)` gives them but each message as a `_Row`,
    parsed in one loop over the decompressed bytes (nearly all of a chunk's records: replay reads tens of
    thousands a second)."""
    if chunk.compression not in ("zstd", "lz4", ""):
        return _as_rows(breakup_chunk(chunk, validate_crc=True))  # mcap names what it cannot decompress
    data = chunk.data
    if chunk.compression == "zstd":
        data = zstandard.ZstdDecompressor().decompress(data, max_output_size=chunk.uncompressed_size)
    elif chunk.compression == "lz4":
        data = lz4.frame.decompress(data)
    if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise ValueError(f"chunk CRC mismatch: expected {chunk.uncompressed_crc:#010x}, "
                         f"got {zlib.crc32(data):#010x}")
    if not isinstance(data, bytes):
        data = bytes(data)  # slices of bytes are the messages' data, copied once
    records: list[McapRecord | _Row] = []
    unpack_head, unpack_message = _RECORD_HEAD.unpack_from, _MESSAGE_RECORD.unpack_from
    end, pos, whole = len(data), 0, _MESSAGE_RECORD.size
    message_op, channel_op, schema_op = int(Opcode.MESSAGE), int(Opcode.CHANNEL), int(Opcode.SCHEMA)
    while pos < end:
        if pos + 9 > end:
            raise ValueError(f"a record cut short at byte {pos} of the chunk")
        if end - pos >= whole:  # read as a message's heads at once: nearly every record is one
            opcode, length, channel_id, sequence, log_time, publish_time = unpack_message(data, pos)
        else:  # too near the end for a message: any message here runs past it
            opcode, length = unpack_head(data, pos)
        start, pos = pos + 9, pos + 9 + length
        if pos > end:
            raise ValueError(f"a record of {length} bytes past the chunk's end at byte {start - 9}")
        if opcode == message_op:
            if length < _MESSAGE_HEAD.size:
                raise ValueError(f"a message record of {length} bytes at byte {start - 9}")
            records.append((channel_id, sequence, log_time, publish_time, data[start + _MESSAGE_HEAD.size:pos]))
        elif opcode in (channel_op, schema_op):
            stream = ReadDataStream(io.BytesIO(data[start:pos]))
            records.append(Channel.read(stream) if opcode == channel_op else Schema.read(stream))
    return records


def _as_rows(records: Iterable[McapRecord]) -> list[McapRecord | _Row]:
    """mcap's records of a chunk with each message as a `_Row`, the form `_chunk_messages` gives."""
    return [(r.channel_id, r.sequence, r.log_time, r.publish_time, r.data) if isinstance(r, Message) else r
            for r in records]


def _channel_info(record: Channel) -> ChannelInfo:
    return ChannelInfo(record.id, record.topic, record.message_encoding, dict(record.metadata), record.schema_id)


def _describe(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    return text if len(text) <= 200 else text[:197] + "..."


# ---------------------------------------------------------------------------------------------- scanning
def scan_file(path: str | Path) -> LogFile:
    """What one file holds: from its summary when it is whole, else by a scan that stops at the damage."""
    path = Path(path)
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        if f.read(8) != MAGIC:
            raise NotADriveLog(path, 0, "not an MCAP file (no MCAP magic)")
        log_file = LogFile(path, size)
        if not _read_summary(f, log_file):
            log_file = LogFile(path, size)
            _scan(f, log_file)
    return log_file


def _read_summary(f: IO[bytes], log_file: LogFile) -> bool:
    """Fill `log_file` from the summary section; False when the file has no usable one."""
    size = log_file.size
    if size < 8 + _FOOTER_SIZE + 8:
        return False
    try:
        f.seek(size - 8)
        if f.read(8) != MAGIC:
            return False
        f.seek(size - 8 - _FOOTER_SIZE)
        footer = next(StreamReader(f, skip_magic=True).records)
        if not isinstance(footer, Footer) or not 8 < footer.summary_start < size:
            return False
        f.seek(0)
        header = next(StreamReader(f, skip_magic=False).records)
        if isinstance(header, Header):
            log_file.profile, log_file.library = header.profile, header.library
        f.seek(footer.summary_start)
        statistics = None
        metadata_offsets = []
        for record in StreamReader(f, skip_magic=True, validate_crcs=True).records:
            if isinstance(record, Channel):
                log_file.channels[record.id] = _channel_info(record)
            elif isinstance(record, Schema):
                log_file.schemas[record.id] = record
            elif isinstance(record, Statistics):
                statistics = record
            elif isinstance(record, ChunkIndex):
                log_file.chunks.append(ChunkRef(record.chunk_start_offset, record.chunk_length - 9,
                                                record.message_start_time, record.message_end_time))
            elif isinstance(record, MetadataIndex):
                metadata_offsets.append(record.offset)
            elif isinstance(record, Footer):
                break
        if statistics is None or (statistics.message_count and not log_file.chunks):
            return False
        log_file.message_counts.update(dict(statistics.channel_message_counts))
        for offset in metadata_offsets:
            f.seek(offset)
            record = next(StreamReader(f, skip_magic=True).records)
            if isinstance(record, Metadata):
                log_file.metadata[record.name] = dict(record.metadata)
    except Exception:  # a damaged summary: scan the data section instead
        return False
    log_file.complete = True
    return True


def _scan(f: IO[bytes], log_file: LogFile) -> None:
    """Walk the records from the start; stop at the footer, the end of the data, or the first damage."""
    path, size = log_file.path, log_file.size
    pos = 8
    while True:
        if pos == size:
            return  # ends on a record boundary without a footer: the recording was cut between chunks
        if size - pos < 9:
            log_file.damage = DriveLogDamaged(path, pos, f"the file ends {size - pos} bytes into a record header: "
                                                         "cut short")
            return
        f.seek(pos)
        opcode, length = _RECORD_HEAD.unpack(f.read(9))
        name = _opcode_name(opcode)
        if opcode not in _VALID_OPCODES and opcode < 0x80:
            hint = " (a zero-filled tail: the file was cut short)" if opcode == 0 else ""
            log_file.damage = DriveLogDamaged(path, pos, f"invalid record opcode 0x{opcode:02X}{hint}")
            return
        if length > MAX_RECORD_BYTES:
            log_file.damage = DriveLogDamaged(path, pos, f"{name} record claims {length} bytes: corrupt")
            return
        if pos + 9 + length > size:
            log_file.damage = DriveLogDamaged(
                path, pos, f"{name} record of {length} bytes runs past the end of the file ({size} bytes): cut short")
            return
        if opcode in (Opcode.FOOTER, Opcode.DATA_END):
            return  # the data section is whole (a summary that did not read is not needed)
        if opcode in (Opcode.HEADER, Opcode.SCHEMA, Opcode.CHANNEL, Opcode.METADATA, Opcode.CHUNK):
            content = f.read(length)
            try:
                _take_record(opcode, content, pos, log_file)
            except Exception as exc:  # mcap and the decompressors raise what they meet
                log_file.damage = DriveLogDamaged(path, pos, f"corrupt {name} record: {_describe(exc)}")
                return
        pos += 9 + length


def _take_record(opcode: int, content: bytes, pos: int, log_file: LogFile) -> None:
    stream = ReadDataStream(io.BytesIO(content))
    if opcode == Opcode.HEADER:
        header = Header.read(stream)
        log_file.profile, log_file.library = header.profile, header.library
    elif opcode == Opcode.CHANNEL:
        channel = Channel.read(stream)
        log_file.channels[channel.id] = _channel_info(channel)
    elif opcode == Opcode.METADATA:
        metadata = Metadata.read(stream)
        log_file.metadata[metadata.name] = dict(metadata.metadata)
    elif opcode == Opcode.SCHEMA:
        schema = Schema.read(stream)
        log_file.schemas[schema.id] = schema
    elif opcode == Opcode.CHUNK:
        chunk = Chunk.read(stream)
        count = 0
        for record in breakup_chunk(chunk, validate_crc=True):
            if isinstance(record, Channel):
                log_file.channels[record.id] = _channel_info(record)
            elif isinstance(record, Schema):
                log_file.schemas[record.id] = record
            elif isinstance(record, Message):
                log_file.message_counts[record.channel_id] += 1
                count += 1
        if count:
            log_file.chunks.append(ChunkRef(pos, len(content), chunk.message_start_time, chunk.message_end_time,
                                            count))


def _opcode_name(opcode: int) -> str:
    try:
        return Opcode(opcode).name.lower().replace("_", " ")
    except ValueError:
        return f"0x{opcode:02X}"


__all__ = ["ChannelInfo", "ChunkRef", "DriveLog", "LogFile", "expand_inputs", "scan_file"]

