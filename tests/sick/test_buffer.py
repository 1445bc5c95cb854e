"""The bounded receive buffer every SICK framer uses."""

from __future__ import annotations

import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.sick.buffer import ReceiveBuffer


def test_feed_find_take_skip() -> None:
    buf = ReceiveBuffer(max_size=64)
    buf.feed(b"junk\x02\x02\x02\x02rest")
    assert len(buf) == 12
    assert buf.find(b"\x02\x02\x02\x02") == 4
    assert buf.find(b"\x02\x02\x02\x02", start=5) == -1
    assert buf.skip(4) == 4 and buf.skipped == 4
    assert buf.peek(4) == b"\x02\x02\x02\x02" and len(buf) == 8
    assert buf.take(8) == b"\x02\x02\x02\x02rest"
    assert len(buf) == 0 and not buf


def test_find_limit_bounds_the_search() -> None:
    buf = ReceiveBuffer()
    buf.feed(b"a" * 100 + b"MARK")
    assert buf.find(b"MARK", 0, limit=50) == -1
    assert buf.find(b"MARK", 0, limit=100) == 100
    assert buf.find(b"MARK", 60, limit=40) == 100


def test_overflow_drops_the_oldest_bytes_and_counts_them() -> None:
    buf = ReceiveBuffer(max_size=10)
    assert buf.feed(b"0123456789") == 0
    assert buf.feed(b"abc") == 3
    assert buf.dropped == 3 and len(buf) == 10
    assert buf.peek(10) == b"3456789abc"


def test_take_more_than_buffered_is_refused() -> None:
    buf = ReceiveBuffer()
    buf.feed(b"abc")
    with pytest.raises(ValueError):
        buf.take(4)
    assert buf.take(3) == b"abc"


def test_byte_at_and_find_byte() -> None:
    buf = ReceiveBuffer()
    buf.feed(b"xx\x02yy\x03")
    buf.skip(1)
    assert buf.find_byte(0x02) == 1 and buf.find_byte(0x03, 2) == 4 and buf.byte_at(4) == 0x03
    with pytest.raises(IndexError):
        buf.byte_at(5)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.binary(max_size=300), st.integers(0, 400)), max_size=30))
def test_behaves_like_a_bytes_queue(operations: list[tuple[bytes, int]]) -> None:
    """Against a plain bytes model: any interleaving of feeds and takes gives the same bytes (no limit hit)."""
    buf = ReceiveBuffer(max_size=1 << 20)
    model = b""
    for data, n in operations:
        buf.feed(data)
        model += data
        n = min(n, len(model))
        assert buf.take(n) == model[:n]
        model = model[n:]
        assert len(buf) == len(model) and buf.peek(len(model)) == model


def test_compaction_keeps_content_over_many_operations() -> None:
    buf = ReceiveBuffer(max_size=1 << 16)
    model = bytearray()
    for i in range(2000):
        chunk = bytes([i % 256]) * 10
        buf.feed(chunk)
        model += chunk
        assert buf.take(9) == bytes(model[:9])
        del model[:9]
    assert len(buf) == 2000 and buf.peek(2000) == bytes(model)


@given(st.binary(max_size=60), st.integers(0, 20), st.integers(0, 70), st.integers(0, 70))
def test_searches_agree_with_bytes_after_consumption(data: bytes, consumed: int, start: int, end: int) -> None:
    """find_byte, rfind_byte, search, search_last and has see the unread bytes only, within [start, end)."""
    buf = ReceiveBuffer()
    buf.feed(b"\x02" * 5 + data)
    buf.consume(min(consumed, len(buf)))
    view = buf.peek(len(buf))
    end = min(end, len(view))
    pattern = re.compile(rb"\x02(?=s)")
    assert buf.find_byte(2, start, end) == view.find(b"\x02", start, max(start, end))
    assert buf.find_byte(2, start) == view.find(b"\x02", start)
    assert buf.rfind_byte(2, start, end) == view.rfind(b"\x02", start, max(start, end))
    matches = [m.start() for m in pattern.finditer(view, start, end)] if start <= end else []
    assert buf.search(pattern, start, end) == (matches[0] if matches else -1)
    assert buf.search_last(pattern, start, end) == (matches[-1] if matches else -1)
    if start <= end:
        assert buf.has(b"\x02s", start, end) == (view.find(b"\x02s", start, end) >= 0)
