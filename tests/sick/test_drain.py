"""`decoded_frames`: the drain-decode-report loop every SICK client, emulator and reader runs over a framer."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.sick.drain import decoded_frames
from drivers.sick.errors import ChecksumError, DecodeError, FramingError, ProtocolError
from drivers.sick.lms import telegrams as T
from drivers.sick.lms.framing import make_framer


class ScriptedFramer:
    """Hands out a fixed sequence: frames, errors to raise, then None (needs more bytes)."""

    def __init__(self, items: list[object]) -> None:
        self.items = list(items)

    def next_frame(self) -> object | None:
        if not self.items:
            return None
        item = self.items.pop(0)
        if isinstance(item, Exception):
            raise item
        return item


def test_frames_decode_in_order_and_every_error_is_reported_with_its_frame() -> None:
    framer = ScriptedFramer(["a", FramingError("cut short"), "bad", "skip", "b"])
    errors: list[tuple[str, object]] = []

    def decode(frame: object) -> str | None:
        if frame == "bad":
            raise DecodeError("bad layout")
        return None if frame == "skip" else f"msg-{frame}"

    out = list(decoded_frames(framer, decode, lambda exc, frame: errors.append((str(exc), frame))))
    assert out == [("a", "msg-a"), ("b", "msg-b")]
    assert errors == [("cut short", None), ("bad layout", "bad")]
    assert framer.items == []


def test_stops_at_need_data_and_resumes_on_the_next_call() -> None:
    framer = ScriptedFramer(["a"])
    assert [m for _, m in decoded_frames(framer, str.upper, lambda exc, frame: None)] == ["A"]
    framer.items = ["b"]
    assert [m for _, m in decoded_frames(framer, str.upper, lambda exc, frame: None)] == ["B"]


def _telegram(i: int) -> bytes:
    return T.encode_telegram(T.ReadRequest(f"Var{i}"), "cola-b")


def test_a_broken_cola_b_checksum_is_reported_and_the_next_telegram_still_decodes() -> None:
    broken = bytearray(_telegram(1))
    broken[-1] ^= 0xFF
    framer = make_framer("cola-b")
    framer.feed(_telegram(0) + bytes(broken) + _telegram(2))
    errors: list[ProtocolError] = []
    names = [m.telegram_name for _, m in decoded_frames(framer, lambda f: T.decode_telegram(f.payload, "cola-b"),
                                                         lambda exc, frame: errors.append(exc))]
    assert names == ["Var0", "Var2"]
    assert len(errors) == 1 and isinstance(errors[0], ChecksumError)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.integers(min_value=1, max_value=40), max_size=6))
def test_every_telegram_comes_out_however_the_stream_is_split(cuts: list[int]) -> None:
    stream = b"".join(_telegram(i) for i in range(3))
    framer = make_framer("cola-b")
    names: list[str] = []
    start = 0
    for size in [*cuts, len(stream)]:
        framer.feed(stream[start:start + size])
        start += size
        names += [m.telegram_name for _, m in decoded_frames(
            framer, lambda f: T.decode_telegram(f.payload, "cola-b"),
            lambda exc, frame, names=names: names.append("error"))]
    assert names == ["Var0", "Var1", "Var2"]
