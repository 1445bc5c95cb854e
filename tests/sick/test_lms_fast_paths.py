"""The LMS1xx hot paths give what the general paths give: framing a whole buffered CoLa-B telegram in place, the
one-struct read of the default scan layout, the cached angle arrays, the read-only decoded arrays."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.sick.drain import pending_frames
from drivers.sick.errors import DecodeError, ProtocolError
from drivers.sick.lms.framing import COLA_B_MARKER, ColaBFramer, Frame, frame_cola_b
from drivers.sick.lms.scan import (
    LmsScan,
    ScanTime,
    decode_scan,
    decode_scan_telegram,
    encode_scan,
    make_scan_telegram,
    scan_from_telegram,
)


class GeneralColaBFramer(ColaBFramer):
    """The framer with its in-place fast path switched off: every call takes the general path."""

    def next_frame(self) -> Frame | None:
        return self._next_frame_general()


def scan_payload(n: int, *, time: bool, rssi: bool = False, start: int = -450000, step: int = 5000,
                 seed: int = 0) -> bytes:
    rng = np.random.default_rng(seed)
    ranges = rng.uniform(0.0, 30.0, n)
    ranges[rng.random(n) < 0.1] = 0.0
    telegram = make_scan_telegram(ranges, start_angle=start, step=step, scan_counter=seed,
                                  time=ScanTime(2026, 12, 16, 21, 19, 56, 386314) if time else None,
                                  rssi=rng.integers(0, 256, n) if rssi else None)
    return encode_scan(telegram, "cola-b")


def framed(data: bytes, cuts: list[int], framer: ColaBFramer) -> list[tuple[str, bytes | str, int]]:
    """Every frame and error of `data` fed in pieces cut at `cuts`, with the skipped-byte counts."""
    out: list[tuple[str, bytes | str, int]] = []
    bounds = [0, *sorted(c % (len(data) + 1) for c in cuts), len(data)]
    for a, b in itertools.pairwise(bounds):
        framer.feed(data[a:b])
        frames, errors = pending_frames(framer)
        out += [("error", type(e).__name__ + str(e), framer.skipped) for e in errors]
        out += [("frame", f.payload, f.skipped) for f in frames]
    return out


PIECES = st.one_of(
    st.builds(lambda n, t: frame_cola_b(scan_payload(n, time=t)), st.integers(0, 40), st.booleans()),
    st.builds(lambda p: frame_cola_b(b"sRA " + p), st.binary(max_size=40)),
    st.builds(lambda p: frame_cola_b(b"sRA " + COLA_B_MARKER + p), st.binary(max_size=20)),  # a marker inside
    st.builds(lambda p: frame_cola_b(b"sRA " + frame_cola_b(b"sSN " + p)), st.binary(max_size=20)),  # a start
    st.builds(lambda p: frame_cola_b(b"sSN " + p)[:-1] + b"\xff", st.binary(min_size=1, max_size=20)),  # bad sum
    st.builds(lambda p, k: frame_cola_b(b"sSN " + p)[:k], st.binary(max_size=20), st.integers(1, 30)),  # cut
    st.binary(max_size=12),  # garbage, stray 0x02 runs included by chance
    st.just(COLA_B_MARKER),
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(PIECES, max_size=8), st.lists(st.integers(0, 10_000), max_size=6))
def test_in_place_framing_gives_the_general_paths_frames_and_errors(pieces: list[bytes], cuts: list[int]) -> None:
    data = b"".join(pieces)
    fast, general = ColaBFramer(max_payload=4096), GeneralColaBFramer(max_payload=4096)
    assert framed(data, cuts, fast) == framed(data, cuts, general)
    assert (fast.frames, fast.errors, fast.skipped) == (general.frames, general.errors, general.skipped)


def test_in_place_framing_splits_a_stream_anywhere_like_the_general_path() -> None:
    data = b"".join(frame_cola_b(scan_payload(30, time=bool(k % 2), seed=k)) for k in range(3))
    for cut in range(len(data) + 1):
        assert framed(data, [cut], ColaBFramer()) == framed(data, [cut], GeneralColaBFramer())


def general_scan(payload: bytes) -> LmsScan:
    return scan_from_telegram(decode_scan_telegram(payload, "cola-b"))


def assert_same_scan(a: LmsScan, b: LmsScan) -> None:
    assert a.telegram == b.telegram and a.valid_count == b.valid_count
    assert a.telegram.header == b.telegram.header and a.telegram.time == b.telegram.time
    for x, y in zip(a[1:8], b[1:8]):
        assert (x is None) == (y is None)
        if x is not None:
            assert x.dtype == y.dtype and np.array_equal(x, y, equal_nan=x.dtype.kind == "f")


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 600), st.booleans(), st.booleans(), st.integers(-450000, 0), st.sampled_from([2500, 5000]),
       st.integers(0, 1000))
def test_default_layout_read_gives_the_general_scan(n: int, time: bool, rssi: bool, start: int, step: int,
                                                    seed: int) -> None:
    payload = scan_payload(n, time=time, rssi=rssi, start=start, step=step, seed=seed)
    assert_same_scan(decode_scan(payload, "cola-b"), general_scan(payload))


@settings(max_examples=300, deadline=None)
@given(st.booleans(), st.integers(0, 2000), st.integers(0, 255), st.integers(0, 3))
def test_default_layout_read_of_damaged_bytes_gives_the_general_result(time: bool, where: int, value: int,
                                                                       how: int) -> None:
    """A changed byte anywhere, or a telegram cut short or run long: the same scan or the same error."""
    payload = bytearray(scan_payload(25, time=time))
    where %= len(payload)
    if how == 0:
        payload[where] = value
    elif how == 1:
        del payload[where:]
    elif how == 2:
        payload[where:where] = bytes([value])
    else:
        payload[16 + where % 60] = value  # the header and channel header, where the layout is judged
    data = bytes(payload)
    try:
        expected: LmsScan | str = general_scan(data)
    except DecodeError as exc:
        expected = str(exc)
    try:
        got: LmsScan | str = decode_scan(data, "cola-b")
    except DecodeError as exc:
        got = str(exc)
    if isinstance(expected, str) or isinstance(got, str):
        assert got == expected
    else:
        assert_same_scan(got, expected)


def test_a_new_scan_configuration_gets_its_own_angles() -> None:
    full = decode_scan(scan_payload(541, time=True), "cola-b")
    narrow = decode_scan(scan_payload(181, time=True, start=0, step=5000), "cola-b")
    fine = decode_scan(scan_payload(541, time=True, start=-450000, step=2500), "cola-b")
    again = decode_scan(scan_payload(541, time=False, seed=3), "cola-b")
    assert again.angles is full.angles  # one configuration, one array
    for scan, start, step in ((full, -450000, 5000), (narrow, 0, 5000), (fine, -450000, 2500)):
        device_deg = (start + step * np.arange(len(scan.ranges))) / 10000.0
        assert np.allclose(scan.angles, np.radians(device_deg - 90.0), atol=1e-12, rtol=0)
    assert narrow.angles is not full.angles and fine.angles is not full.angles


@pytest.mark.parametrize("rssi", [False, True])
def test_decoded_arrays_are_read_only(rssi: bool) -> None:
    for framing in ("cola-a", "cola-b"):
        scan = decode_scan(encode_scan(make_scan_telegram([0.0, 1.0, 2.0], rssi=np.array([1, 2, 3]) if rssi
                                                          else None), framing), framing)
        arrays = [scan.ranges, scan.angles, scan.valid] + ([scan.rssi] if rssi else [])
        for array in arrays:
            assert array is not None and not array.flags.writeable
            with pytest.raises(ValueError):
                array[0] = 0


def test_framing_errors_stay_typed_on_the_fast_path() -> None:
    bad = bytearray(frame_cola_b(scan_payload(10, time=True)))
    bad[-1] ^= 0xFF
    framer = ColaBFramer()
    framer.feed(bytes(bad) + frame_cola_b(scan_payload(10, time=False)))
    frames, errors = pending_frames(framer)
    assert len(frames) == 1 and len(errors) == 1 and isinstance(errors[0], ProtocolError)
