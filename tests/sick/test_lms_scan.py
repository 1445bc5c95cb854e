"""LMDscandata decoding: the real captures, telegrams made here, round trips, validity, fuzzing."""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.sick.capture import read_capture_chunks
from drivers.sick.errors import DecodeError, ProtocolError
from drivers.sick.lms.framing import ColaBFramer, frame_cola_b, xor_checksum
from drivers.sick.lms.scan import (
    Channel,
    LmsScan,
    Position,
    ScanEvent,
    ScanHeader,
    ScanTelegram,
    ScanTime,
    decode_scan,
    decode_scan_telegram,
    encode_scan,
    make_scan_telegram,
)
from drivers.sick.lms.telegrams import RawTelegram, decode_telegram

FRAMINGS = ("cola-a", "cola-b")


@pytest.fixture
def lms111_frames(shared_data: Callable[[str], Path]) -> list[tuple[bytes, bytes]]:
    """(payload, the whole framed telegram) of every telegram in the LMS111 CoLa-B capture."""
    path = shared_data("sick/lms111_colab_20210302.json")
    out = []
    for _, chunk in read_capture_chunks(path, "wireshark-json"):
        framer = ColaBFramer()  # each packet holds exactly one telegram in this capture
        framer.feed(chunk)
        f = framer.next_frame()
        assert f is not None and framer.next_frame() is None and len(framer.buffer) == 0
        out.append((f.payload, chunk))
    return out


# ------------------------------------------------------------------------------------------ real data
@pytest.mark.shared_data
def test_lms111_capture_all_175_scans_decode_exactly(lms111_frames: list[tuple[bytes, bytes]]) -> None:
    frames = lms111_frames
    scans = [decode_scan(p, "cola-b") for p, _ in frames if p.startswith(b"sSN LMDscandata ")]
    assert len(scans) == 175
    for (payload, chunk), scan in zip([f for f in frames if f[0].startswith(b"sSN LMDscandata ")], scans):
        assert len(payload) == 1182 and chunk[-1] == xor_checksum(payload)
        h = scan.header
        assert (h.version, h.serial_number, h.scan_frequency, h.measurement_frequency) == (1, 18090362, 5000, 360)
        (ch,) = scan.telegram.channels16
        assert (ch.name, ch.scale, ch.offset, ch.start_angle, ch.step, ch.values.shape[0]) == \
            ("DIST1", 1.0, 0.0, -450000, 5000, 541)
        assert scan.telegram.time is not None and not scan.telegram.channels8
        assert encode_scan(scan.telegram, "cola-b") == payload  # every field accounted for
    first = scans[0]
    assert first.telegram.channels16[0].values[:4].tolist() == [93, 80, 86, 89]
    assert np.allclose(first.ranges[:4], [0.093, 0.080, 0.086, 0.089])
    assert first.header.device_status == (1, 0) and scans[-1].header.device_status == (0, 0)
    periods = np.diff([s.header.time_since_startup_us for s in scans])
    assert 19_900 <= float(np.median(periods)) <= 20_300
    assert math.isclose(first.angles[0], math.radians(-135.0)) and math.isclose(first.angles[-1], math.radians(135.0))
    assert math.isclose(first.angles[270], 0.0, abs_tol=1e-12)  # the middle beam looks straight ahead


@pytest.mark.shared_data
def test_lms111_capture_sub_minimum_ranges_are_invalid(lms111_frames: list[tuple[bytes, bytes]]) -> None:
    payload = next(p for p, _ in lms111_frames if p.startswith(b"sSN LMDscandata "))
    scan = decode_scan(payload, "cola-b")
    raw = scan.telegram.channels16[0].values
    assert not scan.valid[raw == 0].any()
    assert not scan.valid[scan.ranges < 0.5].any()
    assert scan.valid[(raw >= 500) & (raw <= 50_000)].all()
    assert 100 <= int((scan.ranges < 0.5).sum()) <= 200  # the reference: about 165 of 541 under 0.5 m


@pytest.mark.shared_data
def test_lms111_capture_unknown_telegrams_are_raw(lms111_frames: list[tuple[bytes, bytes]]) -> None:
    messages = [decode_telegram(p, "cola-b") for p, _ in lms111_frames]
    raws = [m for m in messages if isinstance(m, RawTelegram)]
    assert any(m.name == "LIDoutputstate" and m.command == "sSN" for m in raws)
    assert sum(isinstance(m, LmsScan) for m in messages) == 175


@pytest.mark.shared_data
def test_colaa_capture_decodes_exactly(shared_data: Callable[[str], Path]) -> None:
    payload = shared_data("sick/lms1xx_colaa_ssn.txt").read_bytes().strip()
    scan = decode_scan(payload, "cola-a")
    h = scan.header
    assert h.serial_number == 0xA037B9 == 10500025
    assert (h.telegram_counter, h.scan_counter) == (0xC1C3, 0xC1C6)
    (ch,) = scan.telegram.channels16
    assert ch.values.shape[0] == 541 and ch.values[:4].tolist() == [659, 626, 628, 627]
    assert scan.telegram.time is None and scan.telegram.channels8 == ()
    assert encode_scan(scan.telegram, "cola-a") == payload
    assert not scan.valid[ch.values < 500].any() and scan.valid[(ch.values >= 500)].all()


# ------------------------------------------------------------------------------------- made here
def full_telegram() -> ScanTelegram:
    """Every optional block and channel kind present."""
    n = 11
    header = ScanHeader(1, 1, 0xA037B9, (0, 0), 7, 8, 2**32 - 5, 12, (1, 0), (7, 0), 0, 2500, 360,
                        ((123456, 10), (7, 0)))
    ch16 = (Channel("DIST1", 1.0, 0.0, -450000, 2500, np.array([0, 300, 499, 500, 1000, 49_999, 50_000, 50_001,
                                                                 65535, 7000, 8000], np.uint16)),
            Channel("DIST2", 2.0, 1.0, -450000, 2500, np.arange(n, dtype=np.uint16) * 400),
            Channel("RSSI1", 1.0, 0.0, -450000, 2500, np.arange(n, dtype=np.uint16)))
    ch8 = (Channel("RSSI2", 0.5, 0.0, -450000, 2500, np.arange(n, dtype=np.uint8) * 20),)
    return ScanTelegram(header, ch16, ch8, Position(1.0, 2.0, 3.0, 0.0, 0.5, -1.5, 1, 0), "front left",
                        "has spaces  ", ScanTime(2026, 12, 13, 2, 3, 4, 567890), ScanEvent("FDIN", 5, 6, -7))


@pytest.mark.parametrize("framing", FRAMINGS)
def test_every_field_round_trips(framing: str) -> None:
    telegram = full_telegram()
    payload = encode_scan(telegram, framing)  # type: ignore[arg-type]
    assert decode_scan_telegram(payload, framing) == telegram  # type: ignore[arg-type]


@pytest.mark.parametrize("framing", FRAMINGS)
def test_validity_scaling_and_angles(framing: str) -> None:
    scan = decode_scan(encode_scan(full_telegram(), framing), framing)  # type: ignore[arg-type]
    assert scan.valid.tolist() == [False, False, False, True, True, True, True, False, False, True, True]
    assert scan.ranges[4] == pytest.approx(1.0) and scan.valid_count == 6
    assert scan.ranges2 is not None and scan.ranges2[1] == pytest.approx((400 * 2.0 + 1.0) / 1000)
    assert scan.rssi is not None and scan.rssi.tolist() == list(range(11))
    assert scan.rssi2 is not None and scan.rssi2[2] == pytest.approx(20.0)
    assert scan.angles[0] == pytest.approx(math.radians(-135.0))
    assert scan.angle_increment == pytest.approx(math.radians(0.25))
    narrow = decode_scan(encode_scan(full_telegram(), framing), framing, min_range_m=0.2, max_range_m=8.0)  # type: ignore[arg-type]
    assert narrow.valid.tolist() == [False, True, True, True, True, False, False, False, False, True, True]


@pytest.mark.parametrize("framing", FRAMINGS)
def test_synthetic_scan_zero_and_sub_minimum_are_invalid(framing: str) -> None:
    ranges = np.linspace(0.0, 60.0, 541)
    ranges[10] = 0.0
    ranges[11] = 0.3
    scan = decode_scan(encode_scan(make_scan_telegram(ranges), framing), framing)  # type: ignore[arg-type]
    assert scan.ranges.shape == scan.angles.shape == scan.valid.shape == (541,)
    expected = (np.rint(ranges * 1000) >= 500) & (np.rint(ranges * 1000) <= 50_000)
    assert (scan.valid == expected).all() and not scan.valid[[0, 10, 11]].any()


def test_decoded_angles_follow_the_telegrams_own_start_and_step() -> None:
    t = make_scan_telegram(np.ones(5), start_angle=-449997, step=5000)
    scan = decode_scan(encode_scan(t, "cola-b"), "cola-b")
    assert scan.angles[0] == pytest.approx(math.radians(-449997 / 10000 - 90))


@pytest.mark.parametrize("framing", FRAMINGS)
def test_left_over_bytes_are_an_error(framing: str) -> None:
    payload = encode_scan(make_scan_telegram(np.ones(5)), framing)  # type: ignore[arg-type]
    with pytest.raises(DecodeError, match="left over"):
        decode_scan(payload + (b" 0" if framing == "cola-a" else b"\x00"), framing)  # type: ignore[arg-type]
    with pytest.raises(DecodeError):
        decode_scan(payload[:-3], framing)  # type: ignore[arg-type]


def test_bad_cola_a_value_token_is_named() -> None:
    payload = encode_scan(make_scan_telegram(np.ones(5)), "cola-a").replace(b" 3E8 3E8 ", b" 3E8 XYZ ", 1)
    with pytest.raises(DecodeError, match="XYZ"):
        decode_scan(payload, "cola-a")


CHANNEL = st.builds(
    lambda name, scale, offset, start, step, values: Channel(name, scale, offset, start, step, values),
    st.sampled_from(["DIST1", "DIST2", "RSSI1", "RSSI2"]), st.floats(width=32, allow_nan=False),
    st.floats(width=32, allow_nan=False), st.integers(-2**31, 2**31 - 1), st.integers(0, 0xFFFF),
    st.lists(st.integers(0, 0xFFFF), max_size=30).map(lambda v: np.array(v, np.uint16)))
TELEGRAMS = st.builds(
    ScanTelegram,
    st.builds(ScanHeader, st.integers(0, 0xFFFF), st.integers(0, 0xFFFF), st.integers(0, 2**32 - 1),
              st.tuples(st.integers(0, 255), st.integers(0, 255)), st.integers(0, 0xFFFF), st.integers(0, 0xFFFF),
              st.integers(0, 2**32 - 1), st.integers(0, 2**32 - 1), st.tuples(st.integers(0, 255), st.integers(0, 255)),
              st.tuples(st.integers(0, 255), st.integers(0, 255)), st.integers(0, 0xFFFF), st.integers(0, 2**32 - 1),
              st.integers(0, 2**32 - 1),
              st.lists(st.tuples(st.integers(0, 2**32 - 1), st.integers(0, 0xFFFF)), max_size=2).map(tuple)),
    st.lists(CHANNEL, max_size=3).map(tuple),
    st.lists(CHANNEL.map(lambda c: c._replace(values=(c.values & 0xFF).astype(np.uint8))), max_size=2).map(tuple),
    st.none() | st.builds(Position, *[st.floats(width=32, allow_nan=False)] * 6, st.integers(0, 255),
                          st.integers(0, 255)),
    st.none() | st.text(st.characters(min_codepoint=32, max_codepoint=126), max_size=16),
    st.none() | st.text(st.characters(min_codepoint=32, max_codepoint=126), max_size=16),
    st.none() | st.builds(ScanTime, st.integers(0, 0xFFFF), *[st.integers(0, 255)] * 5, st.integers(0, 2**32 - 1)),
    st.none() | st.builds(ScanEvent, st.sampled_from(["FDIN", "ABCD"]), st.integers(0, 2**32 - 1),
                          st.integers(0, 2**32 - 1), st.integers(-2**31, 2**31 - 1)),
    st.sampled_from(["sSN", "sRA"]))


@settings(max_examples=150, deadline=None)
@given(TELEGRAMS, st.sampled_from(FRAMINGS))
def test_scan_round_trip_property(telegram: ScanTelegram, framing: str) -> None:
    payload = encode_scan(telegram, framing)  # type: ignore[arg-type]
    assert decode_scan_telegram(payload, framing) == telegram  # type: ignore[arg-type]
    framer = ColaBFramer()
    framer.feed(frame_cola_b(payload))
    assert framer.next_frame() is not None


@pytest.mark.kernel_bounds
@settings(max_examples=300, deadline=None)
@given(st.sampled_from(FRAMINGS), st.data())
def test_mutated_scans_only_raise_the_codecs_error(framing: str, data: st.DataObject) -> None:
    payload = bytearray(encode_scan(full_telegram() if data.draw(st.booleans())
                                    else make_scan_telegram(np.ones(20)), framing))  # type: ignore[arg-type]
    for _ in range(data.draw(st.integers(1, 5))):
        op = data.draw(st.integers(0, 2))
        i = data.draw(st.integers(16, len(payload) - 1)) if len(payload) > 16 else 0
        if op == 0:
            payload[i] = data.draw(st.integers(0, 255))
        elif op == 1:
            del payload[i:i + data.draw(st.integers(1, 8))]
        else:
            payload[i:i] = data.draw(st.binary(min_size=1, max_size=8))
    with contextlib.suppress(ProtocolError):
        decode_telegram(bytes(payload), framing)  # type: ignore[arg-type]


@settings(max_examples=100, deadline=None)
@given(st.lists(st.integers(0, 0xFFFF), min_size=1, max_size=600), st.integers(-900000, 900000),
       st.integers(1, 10000), st.sampled_from(FRAMINGS),
       st.sampled_from([(1.0, 0.0), (2.0, 0.0), (0.5, 3.0)]))
@pytest.mark.kernel_bounds
def test_fast_decoder_matches_the_pure_python_reference(values: list[int], start: int, step: int, framing: str,
                                                        scale_offset: tuple[float, float]) -> None:
    from drivers.sick.lms.reference import reference_decode

    t = make_scan_telegram([0.0], start_angle=start, step=step)
    ch = Channel("DIST1", scale_offset[0], scale_offset[1], start, step, np.array(values, np.uint16))
    payload = encode_scan(t._replace(channels16=(ch,)), framing)  # type: ignore[arg-type]
    fast = decode_scan(payload, framing)  # type: ignore[arg-type]
    ref = reference_decode(payload, framing)
    assert fast.telegram.channels16[0].values.tolist() == ref["channels"][0]["values"]
    assert np.allclose(fast.ranges, ref["ranges_m"], rtol=0, atol=1e-9)
    assert np.allclose(fast.angles, ref["angles_rad"], rtol=0, atol=1e-12)
    assert fast.valid.tolist() == ref["valid"]


def _general_or_error(payload: bytes, command: str) -> object:
    from drivers.sick.lms.scan import _decode_a_general, _Tokens

    try:
        return _decode_a_general(_Tokens(payload), command)
    except DecodeError:
        return DecodeError


def _fast_or_error(payload: bytes, command: str) -> object:
    from drivers.sick.lms.scan import _decode_a

    try:
        return _decode_a(payload, command)
    except DecodeError:
        return DecodeError


@settings(max_examples=150, deadline=None)
@given(TELEGRAMS, st.data())
def test_cola_a_fast_path_agrees_with_the_general_path(telegram: ScanTelegram, data: st.DataObject) -> None:
    """The numba walk and the general token walker accept the same telegrams and decode them alike."""
    payload = bytearray(encode_scan(telegram, "cola-a"))
    if data.draw(st.booleans()) and len(payload) > 17:  # a mutated copy: both must agree on rejecting it too
        i = data.draw(st.integers(16, len(payload) - 1))
        payload[i:i + data.draw(st.integers(0, 3))] = data.draw(st.sampled_from([b"", b" ", b"0", b"F", b"+", b"X"]))
    fast = _fast_or_error(bytes(payload), telegram.command)
    general = _general_or_error(bytes(payload), telegram.command)
    assert fast == general


def test_the_reference_decoders_range_defaults_are_the_drivers() -> None:
    """The pure-Python oracles keep their own literals on purpose (independent of the code they check); the
    defaults must still be the devices' ones."""
    import inspect

    from daemon.core.lidars import LDMRS_MAX_RANGE_M, LMS_MAX_RANGE_M, MIN_RANGE_M
    from drivers.sick.ldmrs.reference import reference_decode_scan
    from drivers.sick.lms.reference import reference_decode

    for oracle, maximum in ((reference_decode, LMS_MAX_RANGE_M), (reference_decode_scan, LDMRS_MAX_RANGE_M)):
        parameters = inspect.signature(oracle).parameters
        assert (parameters["min_range_m"].default, parameters["max_range_m"].default) == (MIN_RANGE_M, maximum)


def test_the_warm_up_compiles_what_a_default_layout_scan_calls(monkeypatch: pytest.MonkeyPatch) -> None:
    """An LMS1xx streams DIST1 alone by default: its framing checksum and one-call channel read are compiled by
    `warm_up` (the links' constructors, `atlascar2 warm-up`), never by the first scan of a drive."""
    from drivers.sick.lms import kernels as K
    from drivers.sick.lms import scan as lms_scan
    from drivers.sick.lms.client import LmsClient

    monkeypatch.setattr(lms_scan, "_warm", False)
    lms_scan.warm_up()
    compiled = (list(K.xor_fold.signatures), list(K.be_distance_channel.signatures))
    assert all(compiled)
    framer = LmsClient("127.0.0.1", framing="cola-b").framer
    framer.feed(frame_cola_b(encode_scan(make_scan_telegram([1.0, 2.5, 0.0]), "cola-b")))
    frame = framer.next_frame()
    assert frame is not None
    scan = decode_scan(frame.payload, "cola-b")
    assert scan.ranges.tolist() == [1.0, 2.5, 0.0] and scan.valid.tolist() == [True, True, False]
    assert not scan.ranges.flags.writeable and not scan.valid.flags.writeable
    assert (list(K.xor_fold.signatures), list(K.be_distance_channel.signatures)) == compiled
