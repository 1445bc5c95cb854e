"""The sans-IO OBD-II codec: requests, single frames, negative responses, PID tables; garbage never crashes it."""

from __future__ import annotations

import contextlib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.obd2 import codec
from drivers.obd2.codec import NegativeResponse, ObdRequest, PositiveResponse
from drivers.obd2.errors import ObdFrameError, UnknownPidError
from drivers.obd2.guard import TransmitPolicy
from drivers.obd2.pids import BY_NUMBER, all_pids, pid_by_name, pid_by_number, supported_pids


def test_the_reference_speed_example() -> None:
    request = codec.encode_request(ObdRequest(0x01, (0x0D,)))
    assert (request.arbitration_id, bytes(request.data)) == (0x7DF, bytes.fromhex("02010D0000000000"))
    frame = codec.decode_frame(0x7E8, bytes.fromhex("03410D3200000000"))
    assert frame == codec.SingleFrame(0x7E8, bytes.fromhex("410D32"))
    response = codec.parse_payload(0x7E8, frame.payload)
    assert isinstance(response, PositiveResponse)
    assert response.value(0x0D) == pytest.approx(50 / 3.6)  # 0x32 = 50 km/h, in m/s


def test_negative_responses_and_response_pending() -> None:
    refused = codec.parse_payload(0x7E9, bytes.fromhex("7F0131"))
    assert refused == NegativeResponse(0x7E9, 0x01, 0x31) and not refused.pending
    assert "request out of range" in str(refused) and "0x7E9" in str(refused)
    assert codec.parse_payload(0x7E8, bytes.fromhex("7F0178")).pending  # type: ignore[union-attr]
    with pytest.raises(ObdFrameError, match="not 3"):
        codec.parse_payload(0x7E8, bytes.fromhex("7F01"))


def test_several_pids_in_one_answer_are_split_by_the_table() -> None:
    payload = codec.encode_positive(0x01, [(0x0D, b"\x1e"), (0x0C, b"\x1a\xf8"), (0x05, b"\x5a")])
    response = codec.parse_payload(0x7E8, payload)
    assert isinstance(response, PositiveResponse)
    assert list(response.data) == [0x0D, 0x0C, 0x05]
    assert response.value(0x0C) == pytest.approx(0x1AF8 / 4 * 2 * 3.141592653589793 / 60)
    assert response.value(0x05) == 50.0
    with pytest.raises(ObdFrameError, match="needs 2 data bytes, 1 left"):
        codec.parse_payload(0x7E8, bytes.fromhex("410C1a"))
    with pytest.raises(ObdFrameError, match="unknown PID 0xE5 after others"):
        codec.parse_payload(0x7E8, bytes.fromhex("410D1eE50102"))


def test_the_supported_pid_bitmap_is_msb_first() -> None:
    assert supported_pids(0x00)(bytes.fromhex("80000001")) == {0x01, 0x20}
    assert supported_pids(0x20)(bytes.fromhex("00080000")) == {0x20 + 13}
    assert codec.encode_bitmap(0x00, [0x0D, 0x20]) == bytes.fromhex("00080001")


def test_pids_by_name_and_number() -> None:
    assert pid_by_name("vehicle_speed").number == 0x0D
    assert pid_by_number(0xA6).name == "odometer"
    with pytest.raises(UnknownPidError, match="vehicle_speed"):
        pid_by_name("speed")
    with pytest.raises(UnknownPidError):
        pid_by_number(0xE5)
    assert len({p.name for p in all_pids()}) == len(all_pids())


@pytest.mark.parametrize(("pid", "data", "value"), [
    (0x0D, "FF", 255 / 3.6), (0x05, "00", -40.0), (0x0C, "FFFF", 16383.75 * 2 * 3.141592653589793 / 60),
    (0x42, "3A98", 15.0), (0xA6, "000E8140", 95059.2e3), (0x1F, "0E10", 3600.0), (0x11, "FF", 1.0)])
def test_standard_decode_formulas(pid: int, data: str, value: float) -> None:
    assert BY_NUMBER[pid].value(bytes.fromhex(data)) == pytest.approx(value)


def test_segmentation_numbers_consecutive_frames() -> None:
    first, rest = codec.segment(bytes(range(120)))
    assert first[:2] == b"\x10\x78" and len(rest) == 17
    assert [f[0] for f in rest] == [0x20 | (i & 0xF) for i in range(1, 18)]
    assert first[2:] + b"".join(f[1:] for f in rest)[:114] == bytes(range(120))
    assert codec.decode_frame(0x7E8, first) == codec.FirstFrame(0x7E8, 120)


@pytest.mark.parametrize(("arbitration_id", "hex_data", "match"), [
    (0x7E8, "", "empty"), (0x7E8, "0841", "does not fit"), (0x7E8, "00410D", "does not fit"),
    (0x7E8, "1007410D", "not 8"), (0x7E8, "1005410D00000000", "at least 8"), (0x7E8, "F000000000000000", "PCI type"),
    (0x7E0, "03410D3200000000", "not an OBD-II response id")])
def test_malformed_frames_are_refused_clearly(arbitration_id: int, hex_data: str, match: str) -> None:
    with pytest.raises(ObdFrameError, match=match):
        codec.decode_frame(arbitration_id, bytes.fromhex(hex_data))


@settings(max_examples=500, deadline=None)
@given(arbitration_id=st.integers(0x7E8, 0x7EF), data=st.binary(max_size=8))
def test_any_frame_decodes_or_raises_a_frame_error(arbitration_id: int, data: bytes) -> None:
    try:
        frame = codec.decode_frame(arbitration_id, data)
    except ObdFrameError:
        return
    if isinstance(frame, codec.SingleFrame):
        try:
            response = codec.parse_payload(arbitration_id, frame.payload)
        except ObdFrameError:
            return
        if isinstance(response, PositiveResponse):
            for pid in response.data:
                if pid in BY_NUMBER:
                    with contextlib.suppress(ObdFrameError):
                        response.value(pid)


@settings(max_examples=300, deadline=None)
@given(pids=st.lists(st.sampled_from(sorted(BY_NUMBER)), min_size=1, max_size=6, unique=True),
       physical=st.none() | st.integers(0x7E0, 0x7E7), data=st.data())
def test_requests_and_answers_round_trip(pids: list[int], physical: int | None, data: st.DataObject) -> None:
    request = ObdRequest(0x01, tuple(pids), physical or 0x7DF)
    frame = codec.encode_request(request)
    assert TransmitPolicy().classify(frame) == "request"  # everything the client encodes passes the guard
    assert codec.parse_request(frame.arbitration_id, frame.data) == request
    answer = [(pid, data.draw(st.binary(min_size=BY_NUMBER[pid].length, max_size=BY_NUMBER[pid].length)))
              for pid in pids]
    payload = codec.encode_positive(0x01, answer)
    if len(payload) <= 7:
        payload = codec.decode_frame(0x7E8, codec.single_frame(0x7E8, payload).data).payload  # type: ignore[union-attr]
    else:
        first, _rest = codec.segment(payload)
        assert codec.decode_frame(0x7E8, first) == codec.FirstFrame(0x7E8, len(payload))
    response = codec.parse_payload(0x7E8, payload)
    assert isinstance(response, PositiveResponse) and response.data == dict(answer)
