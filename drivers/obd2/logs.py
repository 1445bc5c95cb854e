"""CAN log files through python-can's readers and writers: candump `.log`, `.asc`, `.blf`, `.csv`, `.trc`.

The format follows the file extension, as in `can.LogReader` / `can.Logger`. Reading yields `can.Message`s with
their recorded timestamps (seconds); a file that is not a CAN log raises `CanLogError` with the reason, and
reading stops at the first unreadable record with the frames read so far kept. The error's `offset` is the
byte offset of that record (the start of its line in the text formats), or where a binary reader stopped.
"""

from __future__ import annotations

import logging
import struct
import zlib
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO, Any

import can
from can.io.player import MESSAGE_READERS

from drivers.obd2.errors import CanDriverError

log = logging.getLogger(__name__)
FORMATS: dict[str, str] = {
    ".log": "candump -l text: (timestamp) iface id#data",
    ".asc": "Vector ASCII",
    ".blf": "Vector binary logging format",
    ".csv": "python-can CSV",
    ".trc": "PEAK PCAN-View trace",
}
BLF_MAGIC = b"LOGG"


MAX_BLF_OBJECT = 8 * 1024 * 1024
"""Largest BLF object read (python-can writes containers of 128 KiB); a larger declared size is an error."""


MAX_BLF_CONTAINER = 64 * 1024 * 1024
"""Largest uncompressed BLF container (python-can writes 128 KiB ones): a zlib bomb stops here."""
_BLF_FILE = struct.Struct("<4sL")  # "LOGG", header size
_BLF_OBJECT = struct.Struct("<4sHHLL")  # "LOBJ", header size, header version, object size, object type
_BLF_CONTAINER = struct.Struct("<H6xL4x")  # compression method, uncompressed size
_BLF_LOG_CONTAINER, _BLF_NO_COMPRESSION, _BLF_ZLIB = 10, 0, 2


class CanLogError(CanDriverError):
    """A CAN log that cannot be read or written; `offset` is where reading stopped (bytes), where known."""

    def __init__(self, message: str, offset: int | None = None) -> None:
        super().__init__(message)
        self.offset = offset


class _CountingLines:
    """A text file for python-can's line readers that knows where the line being parsed starts."""

    def __init__(self, raw: IO[bytes]) -> None:
        self._raw = raw
        self.position = 0
        self.record_start = 0
        self.last_line_whole = True
        """False when the last line read has no line end: the file was cut inside it."""

    def __iter__(self) -> _CountingLines:
        return self

    def __next__(self) -> str:
        line = self.readline()
        if not line:
            raise StopIteration
        return line

    def readline(self, size: int = -1) -> str:
        raw = self._raw.readline(size)
        self.record_start = self.position
        self.position += len(raw)
        if raw:
            self.last_line_whole = raw.endswith(b"\n")
        return raw.decode("utf-8", errors="replace")

    def read(self, size: int = -1) -> str:
        raw = self._raw.read(size)
        self.record_start = self.position
        self.position += len(raw)
        return raw.decode("utf-8", errors="replace")

    def close(self) -> None:
        self._raw.close()


class _CountingBytes:
    """A binary file for python-can's BLF reader that knows where its last read started, and whose reads never
    ask for more than what is left of the file nor more than MAX_BLF_OBJECT (python-can reads each object's
    declared size at once: a corrupt size of gigabytes would be allocated before the short read is noticed)."""

    def __init__(self, raw: IO[bytes], path: Path) -> None:
        self._raw = raw
        self._path = path
        self._size = path.stat().st_size
        self.position = 0
        self.record_start = 0

    def read(self, size: int = -1) -> bytes:
        if size > MAX_BLF_OBJECT:
            raise CanLogError(f"{self._path}: at byte {self.position}: a BLF object of {size:,} bytes, more than "
                              f"{MAX_BLF_OBJECT:,}", self.position)
        left = max(0, self._size - self.position)
        data = self._raw.read(left if size < 0 else min(size, left))
        self.record_start = self.position
        self.position += len(data)
        return data

    def seek(self, offset: int, whence: int = 0) -> int:
        self.position = self._raw.seek(offset, whence)
        return self.position

    def tell(self) -> int:
        return self.position

    def close(self) -> None:
        self._raw.close()


def _check_suffix(path: Path) -> None:
    if path.suffix.lower() not in FORMATS:
        raise CanLogError(f"{path}: unsupported CAN log format {path.suffix!r}; use one of "
                          + ", ".join(sorted(FORMATS)))


def check_blf(path: Path) -> None:
    """Walk the objects of a BLF file, and those inside its (decompressed) containers, without decoding them:
    CanLogError for an object smaller than its own header or larger than MAX_BLF_OBJECT, or a container that
    decompresses beyond MAX_BLF_CONTAINER. Anything else wrong is left to python-can's reader to report."""
    with path.open("rb") as f:
        head = f.read(_BLF_FILE.size)
        if len(head) < _BLF_FILE.size:
            return
        f.seek(_BLF_FILE.unpack(head)[1])
        tail = b""
        while len(base := f.read(_BLF_OBJECT.size)) == _BLF_OBJECT.size:
            start = f.tell() - _BLF_OBJECT.size
            signature, _, _, size, kind = _BLF_OBJECT.unpack(base)
            if signature != b"LOBJ":
                return
            _check_blf_size(path, size, start)
            body = f.read(size - _BLF_OBJECT.size)
            f.read(size % 4)
            if kind != _BLF_LOG_CONTAINER or len(body) < _BLF_CONTAINER.size:
                continue
            method, _ = _BLF_CONTAINER.unpack_from(body)
            data = body[_BLF_CONTAINER.size:]
            if method == _BLF_ZLIB:
                inflater = zlib.decompressobj()
                try:
                    data = inflater.decompress(data, MAX_BLF_CONTAINER)
                except zlib.error:
                    return
                if inflater.unconsumed_tail:
                    raise CanLogError(f"{path}: at byte {start}: a BLF container decompresses to more than "
                                      f"{MAX_BLF_CONTAINER:,} bytes", start)
            elif method != _BLF_NO_COMPRESSION:
                continue
            tail = _check_blf_objects(path, tail + data, start)


def _check_blf_objects(path: Path, data: bytes, container: int) -> bytes:
    """Check the objects in a container's data (the container at byte `container`); returns the incomplete last
    one (it goes on in the next)."""
    pos = 0
    while True:
        found = data.find(b"LOBJ", pos, pos + 8)  # objects are padded to 4 bytes
        if found < 0:
            return data[pos:] if pos + 8 > len(data) else b""  # too few bytes yet, or python-can's error to report
        if found + _BLF_OBJECT.size > len(data):
            return data[pos:]
        size = _BLF_OBJECT.unpack_from(data, found)[3]
        _check_blf_size(path, size, container)
        if found + size > len(data):
            return data[found:]
        pos = found + size


def _check_blf_size(path: Path, size: int, offset: int) -> None:
    if size < _BLF_OBJECT.size or size > MAX_BLF_OBJECT:
        raise CanLogError(f"{path}: at byte {offset}: a BLF object declares {size:,} bytes; an object has "
                          f"{_BLF_OBJECT.size} to {MAX_BLF_OBJECT:,}", offset)


def read_log(path: str | Path) -> Iterator[can.Message]:
    """The frames of a CAN log, in file order. Raises `CanLogError` when the file cannot be opened or parsed."""
    path = Path(path)
    _check_suffix(path)
    if not path.is_file():
        raise CanLogError(f"{path}: no such CAN log")
    if path.suffix.lower() == ".blf":
        with path.open("rb") as head:  # python-can's BLF reader leaks its file on a bad header
            if head.read(4) != BLF_MAGIC:
                raise CanLogError(f"{path}: not a BLF file (no 'LOGG' signature)")
    count = 0
    suffix = path.suffix.lower()
    if suffix == ".blf":
        # python-can loops for ever on an object that declares 0 bytes and trusts every declared size: the
        # file's objects are checked first (and _CountingBytes bounds every read).
        check_blf(path)
    raw = path.open("rb")
    tracked: _CountingLines | _CountingBytes = _CountingBytes(raw, path) if suffix == ".blf" else _CountingLines(raw)
    try:
        kwargs: dict[str, Any] = {"relative_timestamp": False} if suffix == ".asc" else {}
        reader = MESSAGE_READERS[suffix](file=tracked, **kwargs)  # type: ignore[arg-type]  # a file-like object
    except Exception as exc:  # python-can's readers raise whatever their parser hits
        raw.close()
        raise CanLogError(f"{path}: cannot open as {FORMATS[suffix]}: {exc}", 0) from exc
    try:
        if isinstance(tracked, _CountingLines):
            # One frame behind: a last line without its line end was cut short, and its frame is not trusted.
            held: can.Message | None = None
            try:
                for msg in reader:
                    if held is not None:
                        count += 1
                        yield held
                    held = msg
            except Exception:
                if held is not None:  # its line ended: the next one is the bad one
                    count += 1
                    yield held
                raise
            if held is not None and not tracked.last_line_whole:
                raise CanLogError(f"{path}: at byte {tracked.record_start}: the last line is cut short (no line "
                                  f"end); {count} frames read before it", tracked.record_start)
            if held is not None:
                count += 1
                yield held
        else:
            for msg in reader:
                count += 1
                yield msg
            declared, size = getattr(reader, "file_size", 0), path.stat().st_size
            if declared > size:  # python-can's BLF reader decodes what a cut container still holds, quietly
                raise CanLogError(f"{path}: at byte {size}: cut short: its header says {declared} bytes; {count} "
                                  "frames read", size)
    except CanLogError:
        raise
    except Exception as exc:
        raise CanLogError(f"{path}: at byte {tracked.record_start}: unreadable after {count} frames: {exc}",
                          tracked.record_start) from exc
    finally:
        stop = getattr(reader, "stop", None)
        if stop is not None:
            stop()
        raw.close()


def write_log(path: str | Path, messages: Iterable[can.Message], *, channel: str = "can0") -> int:
    """Write `messages` to `path` in the format of its extension; returns the number written."""
    path = Path(path)
    _check_suffix(path)
    count = 0
    try:
        with can.Logger(str(path)) as writer:
            for msg in messages:
                if msg.channel is None:
                    msg = can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                                      is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                                      is_error_frame=msg.is_error_frame, dlc=msg.dlc, data=msg.data,
                                      channel=channel, is_rx=msg.is_rx)
                writer.on_message_received(msg)
                count += 1
    except Exception as exc:
        raise CanLogError(f"{path}: cannot write: {exc}") from exc
    return count


class LogRecorder(can.Listener):
    """A notifier listener that records the bus to a log file (any supported format)."""

    def __init__(self, path: str | Path) -> None:
        path = Path(path)
        _check_suffix(path)
        self._writer = can.Logger(str(path))
        self.count = 0

    def on_message_received(self, msg: can.Message) -> None:
        self._writer.on_message_received(msg)
        self.count += 1

    def stop(self) -> None:
        self._writer.stop()
