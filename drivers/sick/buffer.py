"""A bounded receive buffer for stream framers (the h11 `ReceiveBuffer` idea, with a hard size limit).

Every SICK framer (CoLa-A, CoLa-B, LD-MRS) keeps its unparsed bytes in one `ReceiveBuffer`:

    buf = ReceiveBuffer(max_size=1 << 20)
    buf.feed(data)                 # append bytes from the socket; drops the OLDEST bytes beyond max_size
    i = buf.find(b"\\x02\\x02\\x02\\x02")  # index of a marker (relative to the unread data) or -1
    j = buf.rfind_byte(0x02, 0, i)  # the last such byte before an index, or -1
    header = buf.peek(8)           # look without consuming (fewer bytes if fewer are buffered)
    data, start = buf.window()     # the storage itself, for reading a whole telegram in place (hot paths)
    telegram = buf.take(n)         # consume and return n bytes (ValueError if fewer are buffered)
    buf.consume(n)                 # consume n bytes already peeked at, without copying them again
    buf.skip(n)                    # consume and forget up to n bytes (counted in `skipped`)
    len(buf)                       # unread bytes

Searches are bounded: `find(marker, start, limit)` looks at most `limit` bytes past `start`, and a framer
that resyncs never searches the same bytes twice (it skips what it has searched). Consumption is amortised
O(1): consumed bytes are only compacted away once they make up more than half of the storage.

`dropped` counts bytes lost to the size limit, `skipped` bytes thrown away with `skip()` (garbage between
telegrams); both are for diagnostics and never reset by the buffer itself.
"""

from __future__ import annotations

import re

DEFAULT_MAX_SIZE = 1 << 20
"""1 MiB: more than 800 LMS1xx CoLa-B scans or 130 LD-MRS scans; a healthy framer holds far less."""


class ReceiveBuffer:
    """Bytes received but not yet parsed, at most `max_size` of them."""

    __slots__ = ("_data", "_start", "dropped", "max_size", "skipped")

    def __init__(self, max_size: int = DEFAULT_MAX_SIZE) -> None:
        if max_size <= 0:
            raise ValueError(f"max_size must be positive, got {max_size}")
        self._data = bytearray()
        self._start = 0  # index in _data of the first unread byte
        self.max_size = max_size
        self.dropped = 0
        self.skipped = 0

    def __len__(self) -> int:
        return len(self._data) - self._start

    def __bool__(self) -> bool:
        return len(self) > 0

    def feed(self, data: bytes | bytearray | memoryview) -> int:
        """Append `data`; if more than `max_size` bytes would be held, drop the oldest. Returns bytes dropped."""
        self._data += data
        excess = len(self) - self.max_size
        if excess > 0:
            self._start += excess
            self.dropped += excess
            self._compact()
            return excess
        return 0

    def find(self, marker: bytes, start: int = 0, limit: int | None = None) -> int:
        """Index (relative to the unread data) of the first `marker` at or after `start`, or -1.

        With `limit`, only a match that starts within `limit` bytes of `start` is found.
        """
        begin = self._start + max(0, start)
        end = len(self._data) if limit is None else min(len(self._data), begin + limit + len(marker))
        index = self._data.find(marker, begin, end)
        return -1 if index < 0 else index - self._start

    def find_byte(self, value: int, start: int = 0, end: int | None = None) -> int:
        """Index of the first byte equal to `value` in [start, end), or -1."""
        begin = self._start + start if start > 0 else self._start
        if end is None:
            index = self._data.find(value, begin)
        else:
            index = self._data.find(value, begin, self._start + end if end > 0 else self._start)
        return -1 if index < 0 else index - self._start

    def has(self, marker: bytes, start: int, end: int) -> bool:
        """Whether `marker` lies wholly in [start, end) (0 <= start <= end <= len): the framers' fast check."""
        return self._data.find(marker, self._start + start, self._start + end) >= 0

    def search(self, pattern: re.Pattern[bytes], start: int = 0, end: int | None = None) -> int:
        """Index of the first match of `pattern` in [start, end) (matched by `re`, in C), or -1."""
        stop = len(self._data) if end is None else min(len(self._data), self._start + max(0, end))
        match = pattern.search(self._data, self._start + max(0, start), stop)
        return -1 if match is None else match.start() - self._start

    def search_last(self, pattern: re.Pattern[bytes], start: int = 0, end: int | None = None) -> int:
        """Index of the last non-overlapping match of `pattern` in [start, end), or -1 (one pass, in C)."""
        stop = len(self._data) if end is None else min(len(self._data), self._start + max(0, end))
        index = -1
        for match in pattern.finditer(self._data, self._start + max(0, start), stop):
            index = match.start()
        return -1 if index < 0 else index - self._start

    def rfind_byte(self, value: int, start: int = 0, end: int | None = None) -> int:
        """Index of the last byte equal to `value` in [start, end), or -1."""
        stop = len(self._data) if end is None else min(len(self._data), self._start + max(0, end))
        index = self._data.rfind(value, self._start + max(0, start), stop)
        return -1 if index < 0 else index - self._start

    def peek(self, n: int, start: int = 0) -> bytes:
        """Up to `n` unread bytes from `start` on, without consuming them."""
        begin = self._start + max(0, start)
        return bytes(self._data[begin:begin + n])

    def window(self) -> tuple[bytearray, int]:
        """The storage and the index in it of the first unread byte: for a framer's hot path to judge and copy
        a whole telegram in place. Read only, and only until the next call that feeds or consumes."""
        return self._data, self._start

    def byte_at(self, index: int) -> int:
        """The unread byte at `index` (IndexError if there is none)."""
        if not 0 <= index < len(self):
            raise IndexError(f"byte {index} of a {len(self)}-byte buffer")
        return self._data[self._start + index]

    def take(self, n: int) -> bytes:
        """Consume and return exactly `n` bytes."""
        if n < 0 or n > len(self):
            raise ValueError(f"cannot take {n} bytes from a buffer holding {len(self)}")
        out = bytes(self._data[self._start:self._start + n])
        self._start += n
        self._compact()
        return out

    def consume(self, n: int) -> None:
        """Consume `n` bytes already read with `peek` (a whole telegram, not garbage: not counted)."""
        if n < 0 or n > len(self):
            raise ValueError(f"cannot consume {n} bytes from a buffer holding {len(self)}")
        self._start += n
        self._compact()

    def skip(self, n: int) -> int:
        """Consume and forget up to `n` bytes (garbage); counted in `skipped`. Returns how many went."""
        n = max(0, min(n, len(self)))
        self._start += n
        self.skipped += n
        self._compact()
        return n

    def clear(self) -> int:
        """Forget everything unread (a new connection starts clean). Returns how many bytes went."""
        n = len(self)
        self._data.clear()
        self._start = 0
        return n

    def _compact(self) -> None:
        if self._start == len(self._data):
            self._data.clear()
            self._start = 0
        elif self._start > 4096 and self._start * 2 > len(self._data):
            del self._data[:self._start]
            self._start = 0
