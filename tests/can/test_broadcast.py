"""The broadcast decoder's checks (length, CRC, rolling counter) and the vehicle state built from it."""

from __future__ import annotations

import math

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.core.clock import ManualClock, seconds_to_ns
from daemon.core.config.schema import Freshness, Vehicle
from drivers.obd2 import dbc
from drivers.obd2.broadcast import BroadcastDecoder, BroadcastEncoder
from drivers.obd2.driver import BroadcastListener
from drivers.obd2.errors import BroadcastFrameError, CrcError
from drivers.obd2.state import GEAR_RAW, Gear, Source, VehicleStateTracker

DB = dbc.load_dbc()
ENC = BroadcastEncoder(DB)
MS = 1_000_000


def steering(deg: float, counter: int) -> bytes:
    return ENC.encode(0x236, {dbc.STEERING_ANGLE: deg}, counter=counter)


def test_a_clean_counter_sequence_reports_nothing() -> None:
    decoder = BroadcastDecoder(DB)
    for i in range(40):  # wraps 15 -> 0 twice
        decoder.feed(0x236, steering(1.0, i % 16), i * 10 * MS)
    assert decoder.health.total_errors == 0 and decoder.health.frames[0x236] == 40


def test_repeated_and_skipped_counters_are_counted() -> None:
    decoder = BroadcastDecoder(DB)
    for counter in (3, 4, 4, 5, 9, 10, 10, 10, 11):
        decoder.feed(0x236, steering(1.0, counter), 0)
    assert decoder.health.counter_repeated == 3
    assert decoder.health.counter_skipped == 1 and decoder.health.counters_skipped_total == 3
    assert decoder.health.crc_errors == 0


def test_a_bad_crc_is_counted_and_its_values_are_not_used() -> None:
    decoder = BroadcastDecoder(DB)
    tracker = VehicleStateTracker(Vehicle(), Freshness())
    tracker.on_broadcast(decoder.feed(0x236, steering(10.0, 0), 0))  # type: ignore[arg-type]
    bad = bytearray(steering(-300.0, 1))
    bad[7] ^= 0x01
    with pytest.raises(CrcError, match="CRC"):
        decoder.feed(0x236, bytes(bad), 5 * MS)
    assert decoder.health.crc_errors == 1 and decoder.health.frames[0x236] == 1
    state = tracker.snapshot(6 * MS)
    assert state.steering_wheel_angle.value == pytest.approx(math.radians(10.0))
    # the next good frame continues the counter as if the bad frame never counted
    decoder.feed(0x236, steering(-300.0, 1), 10 * MS)
    assert decoder.health.counter_skipped == 0


@pytest.mark.parametrize(("frame_id", "length"), [(0x418, 8), (0x418, 6), (0x210, 8), (0x236, 7), (0x215, 0)])
def test_wrong_lengths_are_refused_with_the_reason(frame_id: int, length: int) -> None:
    decoder = BroadcastDecoder(DB)
    with pytest.raises(BroadcastFrameError, match=f"has {length} bytes"):
        decoder.feed(frame_id, bytes(length), 0)
    assert decoder.health.length_errors[frame_id] == 1
    # and the decoder keeps working
    assert decoder.feed(0x418, bytes([GEAR_RAW[Gear.D]]) + bytes(6), 0) is not None


def test_ids_outside_the_dbc_are_ignored() -> None:
    assert BroadcastDecoder(DB).feed(0x123, bytes(8), 0) is None


@settings(max_examples=300, deadline=None)
@given(frame_id=st.sampled_from([0x200, 0x208, 0x210, 0x215, 0x236, 0x412, 0x418, 0x7E8, 0x000, 0x7FF]),
       data=st.binary(max_size=8))
def test_garbage_gives_a_typed_error_or_a_sample(frame_id: int, data: bytes) -> None:
    decoder = BroadcastDecoder(DB)
    tracker = VehicleStateTracker(Vehicle(), Freshness())
    try:
        sample = decoder.feed(frame_id, data, 0)
    except BroadcastFrameError:
        return
    if sample is not None:
        tracker.on_broadcast(sample)
        tracker.snapshot(0)


# -------------------------------------------------------------------------------------------- the memo
def _outcome(decoder: BroadcastDecoder, frame_id: int, data: bytes, at: int) -> object:
    try:
        return decoder.feed(frame_id, data, at)
    except BroadcastFrameError as exc:
        return type(exc), str(exc)


_PAYLOADS = [steering(5.0, 3), steering(5.0, 4), steering(-20.5, 4), bytes(8), bytes(7), bytes(3),
             bytes([0xFF] * 8), ENC.encode(0x215, {dbc.SPEED_FINE: 42.0}), bytes([0x44]) + bytes(6)]


@settings(max_examples=200, deadline=None)
@given(frames=st.lists(st.tuples(st.sampled_from([0x200, 0x208, 0x210, 0x215, 0x236, 0x412, 0x418, 0x7E8]),
                                 st.one_of(st.sampled_from(_PAYLOADS), st.binary(max_size=8))), max_size=60),
       memo_per_id=st.integers(1, 4))
def test_the_memo_changes_no_sample_and_no_count(frames: list[tuple[int, bytes]], memo_per_id: int) -> None:
    """Repeated, changing, bad and evicted payloads: every sample, every error and every count is what the
    decoder without a memo gives."""
    memo, plain = BroadcastDecoder(DB, memo_per_id=memo_per_id), BroadcastDecoder(DB, memo_per_id=0)
    for i, (frame_id, data) in enumerate(frames):
        assert _outcome(memo, frame_id, data, i) == _outcome(plain, frame_id, data, i)
    assert memo.health == plain.health
    assert plain.memoised == 0 and memo.memoised <= memo_per_id * len(memo.frame_ids)


def test_a_frame_whose_bytes_change_decodes_anew() -> None:
    decoder = BroadcastDecoder(DB)
    speeds = [10.0, 10.0, 20.0, 10.0, 20.0]
    samples = [decoder.feed(0x215, ENC.encode(0x215, {dbc.SPEED_FINE: kmh}), i) for i, kmh in enumerate(speeds)]
    assert [s.signals[dbc.SPEED_FINE] for s in samples if s is not None] == speeds
    assert [s.recv_ns for s in samples if s is not None] == [0, 1, 2, 3, 4]
    assert decoder.memoised == 2 and decoder.health.frames[0x215] == 5


def test_a_sample_changed_by_its_reader_leaves_the_next_decode_alone() -> None:
    decoder = BroadcastDecoder(DB)
    data = ENC.encode(0x215, {dbc.SPEED_FINE: 30.0})
    first = decoder.feed(0x215, data, 0)
    assert first is not None
    first.signals[dbc.SPEED_FINE] = -1.0
    again = decoder.feed(0x215, bytearray(data), 1)  # python-can hands out bytearrays
    assert again is not None and again.signals == {dbc.SPEED_FINE: 30.0}


def test_the_memo_is_bounded_per_id() -> None:
    decoder = BroadcastDecoder(DB, memo_per_id=8)
    for i in range(300):
        decoder.feed(0x215, ENC.encode(0x215, {dbc.SPEED_FINE: i * 0.5}), i)
        decoder.feed(0x236, steering(i * 0.5, i % 16), i)
    assert decoder.memoised == 16
    assert decoder.health.frames[0x215] == decoder.health.frames[0x236] == 300
    assert decoder.health.total_errors == 0


def test_a_repeated_bad_frame_is_counted_every_time() -> None:
    decoder = BroadcastDecoder(DB)
    good = steering(3.0, 7)
    bad = bytearray(good)
    bad[7] ^= 0x10
    decoder.feed(0x236, good, 0)
    for i in range(3):
        with pytest.raises(CrcError):
            decoder.feed(0x236, bytes(bad), i + 1)
        with pytest.raises(BroadcastFrameError, match="has 5 bytes"):
            decoder.feed(0x215, bytes(5), i + 1)
    assert decoder.health.crc_errors == 3 and decoder.health.length_errors[0x215] == 3
    decoder.feed(0x236, good, 10)  # the same bytes again: its repeated counter is still counted
    assert decoder.health.counter_repeated == 1 and decoder.health.frames[0x236] == 2


# ------------------------------------------------------------------------------------------- vehicle state
def tracker(**vehicle: float) -> VehicleStateTracker:
    return VehicleStateTracker(Vehicle.model_validate(vehicle), Freshness(speed_s=0.25, steering_s=0.1, gear_s=0.5))


def feed(t: VehicleStateTracker, frame_id: int, signals: dict[str, float], at_ms: float, counter: int = 0) -> None:
    sample = BroadcastDecoder(DB).feed(frame_id, ENC.encode(frame_id, signals, counter=counter), int(at_ms * MS))
    assert sample is not None
    t.on_broadcast(sample)


def test_speed_prefers_fine_broadcast_then_obd_then_coarse() -> None:
    t = tracker()
    feed(t, 0x215, {dbc.SPEED_FINE: 36.0}, 0)
    t.on_obd_speed(20.0 / 3.6, 0)
    feed(t, 0x412, {dbc.SPEED_COARSE: 10}, 0)
    state = t.snapshot(100 * MS)
    assert (state.speed.value, state.speed.source) == (pytest.approx(10.0), Source.BROADCAST)
    assert state.speed.age_s == pytest.approx(0.1)
    t.on_obd_speed(20.0 / 3.6, 200 * MS)
    feed(t, 0x412, {dbc.SPEED_COARSE: 10}, 300 * MS)
    state = t.snapshot(300 * MS)  # fine speed is 0.3 s old: OBD next
    assert (state.speed.value, state.speed.source) == (pytest.approx(20 / 3.6), Source.OBD)
    state = t.snapshot(500 * MS)  # OBD 0.3 s old: the coarse broadcast is left
    assert (state.speed.value, state.speed.source) == (pytest.approx(10 / 3.6), Source.BROADCAST_COARSE)


def test_no_fresh_speed_gives_none_and_every_reason() -> None:
    t = tracker()
    feed(t, 0x215, {dbc.SPEED_FINE: 36.0}, 0)
    state = t.snapshot(seconds_to_ns(1.0))
    assert state.speed.value is None and state.speed.source is None
    assert "0x215): 1.000 s old (limit 0.25 s)" in state.speed.reason  # type: ignore[operator]
    assert "PID 0x0D" in state.speed.reason and "never received" in state.speed.reason  # type: ignore[operator]
    assert state.raw.speed_fine_kmh == 36.0  # the raw value stays visible for can-dump


def test_road_wheel_angle_uses_ratio_and_offset() -> None:
    t = tracker(steering_ratio=16.0, steering_wheel_offset_deg=8.5)
    feed(t, 0x236, {dbc.STEERING_ANGLE: 8.5 + 160.0}, 0)
    state = t.snapshot(5 * MS)
    assert state.steering_wheel_angle.value == pytest.approx(math.radians(168.5))
    assert state.road_wheel_angle.value == pytest.approx(math.radians(10.0))
    feed(t, 0x236, {dbc.STEERING_ANGLE: 8.5 - 320.0}, 10, counter=1)  # right turn: negative
    assert t.snapshot(10 * MS).road_wheel_angle.value == pytest.approx(math.radians(-20.0))
    stale = t.snapshot(200 * MS)
    assert stale.steering_wheel_angle.value is None and stale.road_wheel_angle.value is None
    assert "0x236" in stale.road_wheel_angle.reason  # type: ignore[operator]


def test_gear_invalid_and_unknown_codes_are_not_a_gear() -> None:
    t = tracker()
    feed(t, 0x418, {dbc.GEAR: 0xFF}, 0)
    assert t.snapshot(0).gear.value is None and "key off" in t.snapshot(0).gear.reason  # type: ignore[operator]
    feed(t, 0x418, {dbc.GEAR: 0x11}, 0)
    assert "unknown gear code 0x11" in t.snapshot(0).gear.reason  # type: ignore[operator]
    feed(t, 0x418, {dbc.GEAR: GEAR_RAW[Gear.R]}, 0)
    assert t.snapshot(100 * MS).gear.value is Gear.R
    assert t.snapshot(600 * MS).gear.value is None


def test_a_reading_is_fresh_up_to_its_limit_with_its_age_and_stale_after_it() -> None:
    t = tracker()
    never = t.snapshot(0)
    assert never.gear.reason == "gear (0x418): never received" and never.gear.source is None
    feed(t, 0x418, {dbc.GEAR: GEAR_RAW[Gear.D]}, 100)
    feed(t, 0x418, {dbc.GEAR: 0xFF}, 200)  # key off, then D again: the latest frame counts
    at_limit = t.snapshot(200 * MS + 500 * MS)
    assert at_limit.gear.reason == "gear reads invalid (0xFF: key off)" and at_limit.gear.age_s == pytest.approx(0.5)
    feed(t, 0x418, {dbc.GEAR: GEAR_RAW[Gear.D]}, 300)
    gear = t.snapshot(300 * MS + 500 * MS).gear
    assert (gear.value, gear.source, gear.recv_ns, gear.age_s) == (Gear.D, Source.BROADCAST, 300 * MS, 0.5)
    stale = t.snapshot(300 * MS + 500 * MS + 1).gear
    assert stale.value is None and stale.reason == "gear (0x418): 0.500 s old (limit 0.5 s)"
    assert (stale.source, stale.recv_ns, stale.age_s) == (None, None, None)
    early = t.snapshot(299 * MS).gear  # a frame stamped after `now` (another clock's stamp): age 0, not negative
    assert early.value is Gear.D and early.age_s == 0.0


# ------------------------------------------------------------------------- the listener's path, no sample
@settings(max_examples=200, deadline=None)
@given(frames=st.lists(st.tuples(st.sampled_from([0x200, 0x208, 0x210, 0x215, 0x236, 0x412, 0x418, 0x7E8]),
                                 st.one_of(st.sampled_from(_PAYLOADS), st.binary(max_size=8))), max_size=60))
def test_signals_give_what_feed_gives_with_the_same_counts(frames: list[tuple[int, bytes]]) -> None:
    """`signals` (the listener's path) and `feed`: the same values, errors and counts, frame by frame."""
    bare, sampled = BroadcastDecoder(DB), BroadcastDecoder(DB)
    for i, (frame_id, data) in enumerate(frames):
        try:
            signals: object = bare.signals(frame_id, data)
        except BroadcastFrameError as exc:
            signals = type(exc), str(exc)
        outcome = _outcome(sampled, frame_id, data, i)
        expected = getattr(outcome, "signals", outcome)
        assert (dict(signals) if isinstance(signals, dict) else signals) == expected
    assert bare.health == sampled.health


def test_the_listener_updates_the_state_and_counts_bad_frames_without_samples() -> None:
    clock = ManualClock(0)
    decoder, state = BroadcastDecoder(DB), VehicleStateTracker(Vehicle(), Freshness())
    listener = BroadcastListener(decoder, state, clock)
    frame = can.Message(arbitration_id=0x215, is_extended_id=False, data=ENC.encode(0x215, {dbc.SPEED_FINE: 36.0}))
    clock.set(5 * MS)
    listener.on_message_received(frame)
    bad = bytearray(steering(10.0, 0))
    bad[7] ^= 0x01
    listener.on_message_received(can.Message(arbitration_id=0x236, is_extended_id=False, data=bad))
    for ignored in (can.Message(arbitration_id=0x215, is_extended_id=True, data=frame.data),
                    can.Message(arbitration_id=0x215, is_extended_id=False, is_remote_frame=True, dlc=8),
                    can.Message(arbitration_id=0x215, is_extended_id=False, is_error_frame=True, data=frame.data)):
        listener.on_message_received(ignored)
    assert listener.bad_frames == 1 and "CRC" in (listener.last_error or "")
    assert decoder.health.frames == {0x215: 1} and decoder.health.crc_errors == 1
    speed = state.snapshot(6 * MS).speed
    assert (speed.value, speed.recv_ns) == (pytest.approx(10.0), 5 * MS)


def test_a_snapshot_is_taken_again_after_any_input_even_at_the_same_instant() -> None:
    """The last snapshot is kept for the same `now_ns` while nothing came in: every input, and a change of
    `obd_status`, must show in the next one."""
    t = tracker()
    first = t.snapshot(10 * MS)
    assert t.snapshot(10 * MS) is first and first.speed.value is None
    assert t.snapshot(11 * MS).time_ns == 11 * MS
    t.obd_status = "unsupported"
    assert "OBD unsupported" in t.snapshot(11 * MS).speed.reason  # type: ignore[operator]
    feed(t, 0x215, {dbc.SPEED_FINE: 36.0}, 11)
    assert t.snapshot(11 * MS).speed.value == pytest.approx(10.0)
    feed(t, 0x215, {dbc.SPEED_FINE: 72.0}, 11)  # the same instant, a new value
    assert t.snapshot(11 * MS).speed.value == pytest.approx(20.0)
    kept = t.snapshot(11 * MS)
    feed(t, 0x200, {}, 11)  # a frame the state does not use changes nothing
    assert t.snapshot(11 * MS) is kept
    feed(t, 0x236, {dbc.STEERING_ANGLE: 90.0}, 11, counter=3)
    feed(t, 0x418, {dbc.GEAR: GEAR_RAW[Gear.R]}, 11)
    feed(t, 0x412, {dbc.SPEED_COARSE: 10}, 11)
    after = t.snapshot(11 * MS)
    assert after.steering_wheel_angle.value == pytest.approx(math.radians(90.0)) and after.gear.value is Gear.R
    assert (after.raw.steering_counter, after.raw.speed_coarse_kmh) == (3, 10)
    t.on_obd_speed(5.0, 11 * MS)
    assert t.snapshot(11 * MS).raw.speed_obd_kmh == 18.0


def test_a_frame_taken_while_a_snapshot_is_built_shows_in_the_next_one_at_that_instant(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A bus without a descriptor is read by python-can's thread: a frame may come in part way through a
    snapshot on the loop. That snapshot may miss it, the next one at the same instant may not."""
    t = tracker()
    feed(t, 0x215, {dbc.SPEED_FINE: 36.0}, 0)
    gear_reading = t._gear_reading

    def frame_arrives(now_ns: int) -> object:
        monkeypatch.undo()
        feed(t, 0x215, {dbc.SPEED_FINE: 72.0}, 1)
        return gear_reading(now_ns)

    monkeypatch.setattr(t, "_gear_reading", frame_arrives)
    assert t.snapshot(5 * MS).speed.value == pytest.approx(10.0)  # built from the frame before
    assert t.snapshot(5 * MS).speed.value == pytest.approx(20.0)
