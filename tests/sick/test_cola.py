"""CoLa-A/CoLa-B framing, argument codecs and typed telegrams: round trips, resync, fuzzing."""

from __future__ import annotations

import contextlib
import subprocess
import sys

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.sick.drain import pending_frames
from drivers.sick.errors import ChecksumError, DecodeError, ProtocolError
from drivers.sick.lms import telegrams as T
from drivers.sick.lms.fields import ColaAReader, parse_cola_a_int
from drivers.sick.lms.framing import ColaAFramer, ColaBFramer, Frame, frame, frame_cola_b, make_framer, xor_checksum
from drivers.sick.lms.kernels import xor_fold

FRAMINGS = ("cola-a", "cola-b")


def drain(framer: ColaAFramer | ColaBFramer) -> tuple[list[Frame], list[ProtocolError]]:
    return pending_frames(framer)


# ------------------------------------------------------------------------------------------ numbers
@pytest.mark.parametrize(("token", "kind", "value"), [
    (b"FFF92230", "i32", -450000), (b"1388", "u32", 5000), (b"+1", "u16", 1), (b"-5", "i16", -5),
    (b"0", "u8", 0), (b"FF", "i8", -1), (b"7FFFFFFF", "i32", 2**31 - 1), (b"a037b9", "u32", 0xA037B9),
])
def test_cola_a_number_rules(token: bytes, kind: str, value: int) -> None:
    assert parse_cola_a_int(token, kind) == value


@pytest.mark.parametrize(("token", "kind"), [(b"", "u8"), (b"100", "u8"), (b"+256", "u8"), (b"-1", "u16"),
                                             (b"XYZ", "u16"), (b"+", "u8"), (b"123456789", "u32")])
def test_cola_a_bad_numbers_are_decode_errors(token: bytes, kind: str) -> None:
    with pytest.raises(DecodeError):
        parse_cola_a_int(token, kind)


def test_cola_a_real_is_ieee_single_hex() -> None:
    assert ColaAReader(b"3F800000 40000000").real() == 1.0
    r = ColaAReader(b"40000000")
    assert r.real() == 2.0 and r.at_end()


def test_xor_checksum_matches_a_plain_fold() -> None:
    data = bytes(range(256)) * 5 + b"\x17"
    expected = 0
    for b in data:
        expected ^= b
    assert xor_checksum(data) == expected and xor_checksum(b"") == 0


@given(st.binary(max_size=3000))
def test_the_clients_compiled_checksum_equals_numpys(data: bytes) -> None:
    assert xor_fold(data) == xor_checksum(data)


def test_a_framer_with_the_compiled_checksum_frames_and_rejects_as_the_default() -> None:
    good, bad = frame_cola_b(b"sRA STlms 7"), bytearray(frame_cola_b(b"sRA STlms 8"))
    bad[-1] ^= 0x40
    for checksum in (xor_checksum, xor_fold):
        framer = make_framer("cola-b", checksum=checksum)
        framer.feed(bytes(bad) + good)  # the bad one by the fast path, then the general one words the error
        frames, errors = drain(framer)
        assert [f.payload for f in frames] == [b"sRA STlms 7"]
        assert len(errors) == 1 and isinstance(errors[0], ChecksumError) and "checksum 0x" in str(errors[0])


def test_the_scan_client_frames_with_the_compiled_checksum() -> None:
    from drivers.sick.lms.client import LmsClient

    client = LmsClient("127.0.0.1", framing="cola-b", name="front")
    assert isinstance(client.framer, ColaBFramer) and client.framer.checksum is xor_fold


# ------------------------------------------------------------------------------------------ framing
def test_cola_b_frame_layout() -> None:
    raw = frame_cola_b(b"sRN STlms")
    assert raw[:4] == b"\x02\x02\x02\x02" and raw[4:8] == (9).to_bytes(4, "big") and raw[8:-1] == b"sRN STlms"
    assert raw[-1] == xor_checksum(b"sRN STlms")


@pytest.mark.parametrize("framing", FRAMINGS)
def test_garbage_before_and_between_is_skipped_and_counted(framing: str) -> None:
    framer = make_framer(framing)  # type: ignore[arg-type]
    framer.feed(b"hello" + frame(b"sRN STlms", framing) + b"\xff\xfe" + frame(b"sMN Run", framing))  # type: ignore[arg-type]
    frames, errors = drain(framer)
    assert [f.payload for f in frames] == [b"sRN STlms", b"sMN Run"] and not errors
    assert frames[0].skipped == 5 and frames[1].skipped == 2 and framer.skipped == 7


def test_bad_checksum_is_consumed_then_reported() -> None:
    framer = ColaBFramer()
    bad = bytearray(frame_cola_b(b"sRN STlms"))
    bad[-1] ^= 0x55
    framer.feed(bytes(bad) + frame_cola_b(b"sMN Run"))
    with pytest.raises(ChecksumError):
        framer.next_frame()
    assert framer.next_frame() == Frame(b"sMN Run", "cola-b", 0)


def test_truncated_cola_b_telegram_does_not_eat_the_next() -> None:
    whole = frame_cola_b(b"sSN LMDscandata " + bytes(200))
    framer = ColaBFramer()
    framer.feed(whole[:60] + frame_cola_b(b"sMN Run") + whole + whole)
    frames, errors = drain(framer)
    # Found by where the next telegram starts, before any checksum: the cut one is never taken for whole.
    assert len(errors) == 1 and not isinstance(errors[0], ChecksumError) and "cut short" in str(errors[0])
    assert [f.payload[:7] for f in frames] == [b"sMN Run", b"sSN LMD", b"sSN LMD"]


def test_truncated_cola_a_telegram_is_reported_and_the_next_decodes() -> None:
    framer = ColaAFramer()
    framer.feed(b"\x02sSN LMDscandata 1 1 A0" + b"\x02sMN Run\x03")
    frames, errors = drain(framer)
    assert len(errors) == 1 and [f.payload for f in frames] == [b"sMN Run"]


def test_absurd_cola_b_length_resyncs() -> None:
    framer = ColaBFramer(max_payload=1000)
    framer.feed(b"\x02\x02\x02\x02\x7f\xff\xff\xffsSN LMDscandata " + frame_cola_b(b"sMN Run"))
    frames, errors = drain(framer)
    assert len(errors) == 1 and "exceeds" in str(errors[0]) and [f.payload for f in frames] == [b"sMN Run"]


@pytest.mark.parametrize("stray", [b"\x02", b"\x02\x02", b"\x02\x02\x02", b"\x02\x02\x02\x02\x00\x00"])
def test_stray_stx_bytes_before_a_marker_do_not_hide_it(stray: bytes) -> None:
    framer = ColaBFramer()
    framer.feed(stray + frame_cola_b(b"sMN Run") + stray + frame_cola_b(b"sRN STlms"))
    frames, errors = drain(framer)
    assert [f.payload for f in frames] == [b"sMN Run", b"sRN STlms"] and not errors


def test_cola_a_without_etx_is_bounded() -> None:
    framer = ColaAFramer(max_payload=100)
    framer.feed(b"\x02sSN " + b"A" * 150)
    frames, errors = drain(framer)
    assert not frames and len(errors) == 1
    assert len(framer.buffer) == 0
    framer.feed(b"\x02sMN Run\x03")
    assert [f.payload for f in drain(framer)[0]] == [b"sMN Run"]


@pytest.mark.parametrize("framing", FRAMINGS)
def test_flood_without_markers_keeps_memory_bounded(framing: str) -> None:
    framer = make_framer(framing, max_payload=4096)  # type: ignore[arg-type]
    chunk = (b"\x02" if framing == "cola-a" else b"") + b"A" * 65536
    for _ in range(50):  # 3.2 MB of junk
        framer.feed(chunk)
        drain(framer)
        assert len(framer.buffer) <= framer.buffer.max_size


# ------------------------------------------------------------------------------------------ typed telegrams
SECTORS = st.lists(st.builds(T.Sector, st.integers(0, 2**32 - 1), st.integers(-2**31, 2**31 - 1),
                             st.integers(-2**31, 2**31 - 1)), min_size=0, max_size=3).map(tuple)
U8 = st.integers(0, 255)
NAME = st.text(st.characters(min_codepoint=0x41, max_codepoint=0x7A).filter(str.isalnum), min_size=1, max_size=16)
TEXT = st.text(st.characters(min_codepoint=0x20, max_codepoint=0x7E), max_size=20)

MESSAGES = st.one_of(
    st.builds(T.SetAccessMode, U8, st.integers(0, 2**32 - 1)),
    st.builds(T.SetHostCola, U8),
    st.builds(T.ReadRequest, NAME.filter(lambda n: n != "LMDscandata")),
    st.builds(T.WriteReply, NAME),
    st.builds(T.MethodCall, st.sampled_from(["LMCstartmeas", "LMCstopmeas", "Run", "mEEwriteall"])),
    st.builds(T.MethodReply, st.sampled_from(["LMCstartmeas", "Run", "SetAccessMode", "mEEwriteall"]), U8),
    st.builds(T.EventRequest, NAME, U8),
    st.builds(T.EventReply, NAME, U8),
    st.builds(T.ErrorReply, code=st.integers(0, 0xFFFF)),
    st.builds(T.ScanConfig, frequency=st.integers(0, 2**32 - 1), sectors=SECTORS),
    st.builds(T.SetScanConfig, frequency=st.integers(0, 2**32 - 1), sectors=SECTORS),
    st.builds(T.SetScanConfigReply, U8, st.integers(0, 2**32 - 1), SECTORS),
    st.builds(T.OutputRange, sectors=SECTORS),
    st.builds(T.SetOutputRange, sectors=SECTORS),
    st.builds(T.SetDataConfig, *([U8] * 11), st.integers(0, 0xFFFF)),
    st.builds(T.DataConfig, *([U8] * 11), st.integers(0, 0xFFFF)),
    st.builds(T.LmsState, st.integers(0, 0xFFFF), U8, TEXT, TEXT),
    st.builds(T.StringVariable, st.sampled_from(["FirmwareVersion", "LocationName", "SerialNumber"]), TEXT),
    st.builds(T.DeviceIdent, TEXT, TEXT),
    st.builds(T.SetMeanFilter, U8, st.integers(0, 0xFFFF), U8),
    st.builds(T.MeanFilter, U8, st.integers(0, 0xFFFF), U8),
    st.builds(T.SetParticleFilter, U8, st.integers(0, 0xFFFF)),
    st.builds(T.ParticleFilter, U8, st.integers(0, 0xFFFF)),
    st.builds(T.SetFogFilter, U8),
    st.builds(T.FogFilter, U8),
    st.builds(T.UIntVariable, st.just("ODoprh"), st.integers(0, 2**32 - 1)),
    st.builds(T.UIntVariable, st.just("SCdevicestate"), U8),
)


@settings(max_examples=300, deadline=None)
@given(MESSAGES, st.sampled_from(FRAMINGS))
def test_every_message_round_trips(message: T.Telegram, framing: str) -> None:
    raw = T.encode_telegram(message, framing)  # type: ignore[arg-type]
    framer = make_framer(framing)  # type: ignore[arg-type]
    framer.feed(raw)
    frames, errors = drain(framer)
    assert not errors and len(frames) == 1
    assert T.decode_telegram(frames[0].payload, framing) == message  # type: ignore[arg-type]


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(MESSAGES, min_size=1, max_size=8), st.sampled_from(FRAMINGS), st.data())
def test_split_stream_with_garbage_yields_the_same_telegrams(messages: list[T.Telegram], framing: str,
                                                             data: st.DataObject) -> None:
    # Garbage without start markers between telegrams; the stream is cut at arbitrary points.
    no_marker = st.binary(max_size=20).map(lambda b: bytes(x for x in b if x not in (2, 3)))
    stream = b""
    for m in messages:
        stream += data.draw(no_marker) + T.encode_telegram(m, framing)  # type: ignore[arg-type]
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=10)))
    framer = make_framer(framing)  # type: ignore[arg-type]
    decoded = []
    for a, b in zip([0, *cuts], [*cuts, len(stream)]):
        framer.feed(stream[a:b])
        frames, errors = drain(framer)
        assert not errors
        decoded += [T.decode_telegram(f.payload, framing) for f in frames]  # type: ignore[arg-type]
    assert decoded == messages


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(MESSAGES, min_size=1, max_size=6), st.sampled_from(FRAMINGS), st.data())
def test_any_garbage_between_telegrams_never_hides_them(messages: list[T.Telegram], framing: str,
                                                        data: st.DataObject) -> None:
    """Garbage of any bytes (0x02 and 0x03 included, but no whole CoLa-B marker + command) between telegrams:
    every telegram still comes out, in order; the garbage may add framing errors and junk frames only."""
    junk = st.binary(max_size=24).filter(lambda b: b"\x02\x02\x02\x02" not in b)
    stream = b""
    for m in messages:
        stream += data.draw(junk) + T.encode_telegram(m, framing)  # type: ignore[arg-type]
    framer = make_framer(framing)  # type: ignore[arg-type]
    decoded = []
    for i in range(0, len(stream), 7):
        framer.feed(stream[i:i + 7])
        for f in drain(framer)[0]:
            with contextlib.suppress(ProtocolError):
                decoded.append(T.decode_telegram(f.payload, framing))  # type: ignore[arg-type]
    it = iter(decoded)
    assert all(any(m == d for d in it) for m in messages), (messages, decoded)


def test_stream_fed_one_byte_at_a_time() -> None:
    messages = [T.SetAccessMode(), T.MethodReply("Run", 1), T.OutputRange((T.Sector(5000, -449997, 2249997),))]
    for framing in FRAMINGS:
        stream = b"".join(T.encode_telegram(m, framing) for m in messages)  # type: ignore[arg-type]
        framer = make_framer(framing)  # type: ignore[arg-type]
        out = []
        for i in range(len(stream)):
            framer.feed(stream[i:i + 1])
            out += [T.decode_telegram(f.payload, framing) for f in drain(framer)[0]]  # type: ignore[arg-type]
        assert out == messages


def test_unknown_telegrams_are_raw_never_errors() -> None:
    m = T.decode_telegram(b"sSN LIDoutputstate \x00\x01t*", "cola-b")
    assert isinstance(m, T.RawTelegram) and m.name == "LIDoutputstate" and m.args == b"\x00\x01t*"
    assert T.encode_payload(m, "cola-b") == b"sSN LIDoutputstate \x00\x01t*"
    a = T.decode_telegram(b"sRA LIDinputstate 0 1 0 0", "cola-a")
    assert isinstance(a, T.RawTelegram) and a.to_dict()["args_text"] == "0 1 0 0"


def test_device_error_reply_in_both_framings() -> None:
    assert T.decode_telegram(b"sFA 5", "cola-a") == T.ErrorReply(code=5)
    assert T.decode_telegram(b"sFA \x00\x0a", "cola-b") == T.ErrorReply(code=10)
    assert T.decode_telegram(b"sFA\x00\x0a", "cola-b") == T.ErrorReply(code=10)
    assert T.ErrorReply(code=10).description == "variable write access denied"


def test_cola_a_strings_may_hold_spaces() -> None:
    m = T.decode_telegram(b"sRA FirmwareVersion 9 V1.80.2  ", "cola-a")
    assert m == T.StringVariable("FirmwareVersion", "V1.80.2  ")


@pytest.mark.parametrize(("payload", "framing"), [
    (b"sAN SetAccessMode", "cola-b"),                 # argument missing
    (b"sAN SetAccessMode \x01\x02", "cola-b"),        # bytes left over
    (b"sRA LMPscancfg 1388 1 1388 FFF92230", "cola-a"),  # stop angle missing
    (b"xyz", "cola-a"), (b"", "cola-b"), (b"sRN\x00", "cola-b"),
])
def test_malformed_known_telegrams_are_decode_errors(payload: bytes, framing: str) -> None:
    with pytest.raises(DecodeError):
        T.decode_telegram(payload, framing)  # type: ignore[arg-type]


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=200), st.sampled_from(FRAMINGS))
def test_random_payloads_only_raise_the_codecs_error(payload: bytes, framing: str) -> None:
    with contextlib.suppress(ProtocolError):
        T.decode_telegram(payload, framing)  # type: ignore[arg-type]


@settings(max_examples=300, deadline=None)
@given(MESSAGES, st.sampled_from(FRAMINGS), st.data())
def test_mutated_telegrams_only_raise_the_codecs_error(message: T.Telegram, framing: str,
                                                       data: st.DataObject) -> None:
    payload = bytearray(T.encode_payload(message, framing))  # type: ignore[arg-type]
    for _ in range(data.draw(st.integers(1, 4))):
        if payload and data.draw(st.booleans()):
            payload[data.draw(st.integers(0, len(payload) - 1))] = data.draw(U8)
        else:
            cut = data.draw(st.integers(0, len(payload)))
            payload = payload[:cut] + data.draw(st.binary(max_size=4)) + payload[cut:]
    with contextlib.suppress(ProtocolError):
        T.decode_telegram(bytes(payload), framing)  # type: ignore[arg-type]


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=3000), st.sampled_from(FRAMINGS))
def test_random_streams_only_raise_framing_errors_and_settle(stream: bytes, framing: str) -> None:
    framer = make_framer(framing, max_payload=512)  # type: ignore[arg-type]
    framer.feed(stream)
    frames, _ = drain(framer)
    for f in frames:
        with contextlib.suppress(ProtocolError):
            T.decode_telegram(f.payload, framing)  # type: ignore[arg-type]


@settings(max_examples=150, deadline=None)
@given(MESSAGES)
def test_every_message_has_a_json_dict(message: T.Telegram) -> None:
    import json

    out = json.loads(json.dumps(message.to_dict()))
    assert out["type"] == type(message).__name__ and out["command"] == message.command


def test_framing_a_capture_needs_no_numba() -> None:
    """The CoLa framers and their checksum are plain numpy: decoding a capture starts without any JIT."""
    code = ("import sys\n"
            "from drivers.sick.lms.framing import ColaBFramer, frame_cola_b\n"
            "framer = ColaBFramer()\n"
            "framer.feed(frame_cola_b(b'sRA STlms 7'))\n"
            "assert framer.next_frame().payload == b'sRA STlms 7'\n"
            "print('numba' in sys.modules)\n")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert run.stdout.strip() == "False"
