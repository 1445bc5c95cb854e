"""The drive-log format: what is written reads back, in time order, across rotated files; damage is named."""

from __future__ import annotations

from pathlib import Path

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from daemon.recording.errors import DriveLogDamaged, NotADriveLog, RecordingWriteError
from daemon.recording.format import (
    CanChannel,
    CanFrame,
    JsonRecord,
    LidarChannel,
    LidarChunk,
    decode_can,
    encode_can,
)
from daemon.recording.reader import DriveLog, scan_file
from daemon.recording.writer import DriveLogWriter, Rotation, rotated_path

MS = 1_000_000
T0 = 5_000_000_000


def _write_session(path: Path, count: int = 300, **options: object) -> list[tuple[str, int, bytes]]:
    """Lidar chunks, CAN frames and JSON decisions interleaved 1 ms apart; returns (kind, t, payload) written."""
    written = []
    writer = DriveLogWriter(path, lidars=[LidarChannel("lms_left", "cola-b", "lms1xx", "127.0.0.1", 2112)],
                            can_buses=[CanChannel("can0", "virtual", "atlascar2")], config_yaml="planner: {}\n",
                            fsync=False, **options)  # type: ignore[arg-type]  # writer options
    for i in range(count):
        t = T0 + i * MS
        if i % 3 == 0:
            data = f"lidar {i} ".encode() * 20
            writer.write_lidar("lms_left", data, t, connection=i // 100)
            written.append(("lidar", t, data))
        elif i % 3 == 1:
            msg = can.Message(arbitration_id=0x236, is_extended_id=False, data=[i & 0xFF, 2, 3], timestamp=i / 1e3)
            writer.write_can("can0", msg, t)
            written.append(("can", t, bytes(msg.data)))
        else:
            data = b'{"cycle":%d}' % i
            writer.write_json("atlascar2/decision", data, t)
            written.append(("json", t, data))
    writer.close()
    return written


def _read_back(log: DriveLog) -> list[tuple[str, int, bytes]]:
    out = []
    for m in log.messages():
        if isinstance(m, LidarChunk):
            out.append(("lidar", m.recv_ns, m.data))
        elif isinstance(m, CanFrame):
            out.append(("can", m.recv_ns, bytes(m.message.data)))
        else:
            out.append(("json", m.recv_ns, m.payload))
    return out


def test_a_session_reads_back_exactly_with_channels_and_config(tmp_path: Path) -> None:
    path = tmp_path / "drive.mcap"
    written = _write_session(path)
    log = DriveLog.open(path, strict=True)
    assert _read_back(log) == written
    assert log.files[0].complete and not log.damage
    assert log.config_yaml == "planner: {}\n"
    assert log.recording["clock"] == "monotonic" and log.recording["format_version"] == "1"
    lidar = log.lidars()["lms_left"]
    assert (lidar.protocol, lidar.kind, lidar.host, lidar.port) == ("cola-b", "lms1xx", "127.0.0.1", 2112)
    assert log.message_counts() == {"/lidar/lms_left/rx": 100, "/can/can0": 100, "atlascar2/decision": 100}
    assert (log.start_ns, log.end_ns) == (T0, T0 + 299 * MS)
    connections = {m.connection for m in log.messages() if isinstance(m, LidarChunk)}
    assert connections == {0, 1, 2}


def test_can_frames_keep_every_field() -> None:
    msg = can.Message(timestamp=12.5, arbitration_id=0x18DAF110, is_extended_id=True, is_fd=True,
                      bitrate_switch=True, error_state_indicator=True, is_rx=False, dlc=9, data=bytes(range(12)))
    back = decode_can(encode_can(msg), "can1")
    assert back.equals(msg, timestamp_delta=0.0, check_channel=False)
    assert back.channel == "can1"
    remote = can.Message(arbitration_id=0x7DF, is_extended_id=False, is_remote_frame=True, dlc=8)
    assert decode_can(encode_can(remote)).equals(remote, timestamp_delta=None, check_channel=False)
    with pytest.raises(ValueError):
        decode_can(b"short")


def test_chunks_close_on_log_time_so_the_same_inputs_give_the_same_bytes(tmp_path: Path) -> None:
    _write_session(tmp_path / "a.mcap", chunk_interval_s=0.05)
    _write_session(tmp_path / "b.mcap", chunk_interval_s=0.05)
    assert (tmp_path / "a.mcap").read_bytes() == (tmp_path / "b.mcap").read_bytes()
    assert len(scan_file(tmp_path / "a.mcap").chunks) == 6  # 300 ms of messages, a chunk per 50 ms


def test_rotation_by_size_and_by_duration_reads_as_one_log(tmp_path: Path) -> None:
    written = _write_session(tmp_path / "size" / "drive.mcap", rotation=Rotation(max_bytes=4000),
                             chunk_interval_s=0.02)
    files = sorted((tmp_path / "size").glob("*.mcap"))
    assert len(files) > 2 and files[0].name == "drive.mcap" and files[1].name == "drive_001.mcap"
    log = DriveLog.open(tmp_path / "size", strict=True)
    assert _read_back(log) == written
    for f in log.files:  # every file is complete in itself: channels, configuration, index
        assert f.complete and f.metadata["atlascar2.config"]["yaml"] == "planner: {}\n"
        assert {c.topic for c in f.channels.values()} >= {"/lidar/lms_left/rx", "/can/can0"}
    assert [int(f.metadata["atlascar2.recording"]["file_index"]) for f in log.files] == list(range(len(files)))

    _write_session(tmp_path / "time" / "drive.mcap", rotation=Rotation(max_bytes=None, max_duration_s=0.1),
                   chunk_interval_s=0.05)
    by_time = DriveLog.open(tmp_path / "time")
    assert len(by_time.files) == 3
    assert all(f.end_ns - f.start_ns < 110 * MS for f in by_time.files)  # type: ignore[operator]  # files hold messages


def test_messages_come_in_time_order_across_files_and_out_of_order_writes(tmp_path: Path) -> None:
    """Two sources whose receive times interleave (a CAN thread and the loop) still read back in time order."""
    path = tmp_path / "drive.mcap"
    writer = DriveLogWriter(path, fsync=False, chunk_interval_s=0.01, rotation=Rotation(max_bytes=2000))
    times = [T0 + ((i * 7919) % 500) * MS // 10 for i in range(500)]  # a permutation of 0..49.9 ms
    for i, t in enumerate(times):
        writer.write_json("k", b"%d" % i, t)
    writer.close()
    log = DriveLog.open(tmp_path)
    got = [m.recv_ns for m in log.messages()]
    assert got == sorted(times) and len(log.files) > 1
    window = [m.recv_ns for m in log.messages(start_ns=T0 + 10 * MS, end_ns=T0 + 20 * MS)]
    assert window == [t for t in sorted(times) if T0 + 10 * MS <= t < T0 + 20 * MS]


def test_topics_filter(tmp_path: Path) -> None:
    _write_session(tmp_path / "d.mcap")
    log = DriveLog.open(tmp_path / "d.mcap")
    assert {type(m) for m in log.messages(topics=["/can/can0"])} == {CanFrame}
    assert all(isinstance(m, JsonRecord) and m.value()["cycle"] % 3 == 2
               for m in log.messages(topics=["atlascar2/decision"]))


# ------------------------------------------------------------------------------------------------- damage
class _Log:
    """A written log's bytes and messages (a short repr: hypothesis prints its arguments)."""

    def __init__(self, path: Path) -> None:
        self.written = _write_session(path, count=240, chunk_interval_s=0.03)
        self.content = path.read_bytes()
        self.chunks = scan_file(path).chunks

    def __repr__(self) -> str:
        return f"<drive log of {len(self.content)} bytes>"


@pytest.fixture(scope="module")
def chunked_log(tmp_path_factory: pytest.TempPathFactory) -> _Log:
    return _Log(tmp_path_factory.mktemp("log") / "drive.mcap")


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.data())
def test_a_log_cut_anywhere_keeps_every_chunk_before_the_cut(
        tmp_path: Path, chunked_log: _Log, data: st.DataObject) -> None:
    content, written = chunked_log.content, chunked_log.written
    cut = data.draw(st.integers(8, len(content) - 1))
    path = tmp_path / "cut.mcap"
    path.write_bytes(content[:cut])
    whole = [c for c in chunked_log.chunks if c.offset + 9 + c.length <= cut]
    log = DriveLog.open(path)
    got = _read_back(log)
    assert got == written[:len(got)]  # a prefix: nothing invented, nothing out of order
    last = whole[-1].end_ns if whole else -1
    assert len(got) == sum(1 for _, t, _ in written if t <= last)  # every whole chunk, nothing of a cut one
    if log.damage:
        damage = log.damage[0]
        assert damage.path == path and damage.offset is not None and 8 <= damage.offset < cut
        assert f"at byte {damage.offset}" in str(damage)
        with pytest.raises(DriveLogDamaged):
            DriveLog.open(path, strict=True)


def test_corrupt_chunk_and_zero_filled_tail_are_named_with_their_offset(tmp_path: Path, chunked_log: _Log) -> None:
    content, written = chunked_log.content, chunked_log.written
    first, second = chunked_log.chunks[:2]
    flipped = bytearray(content)
    flipped[second.offset + 9 + second.length - 20] ^= 0xFF  # inside the second chunk's compressed data
    path = tmp_path / "flipped.mcap"
    path.write_bytes(flipped)
    log = DriveLog.open(path)
    got = _read_back(log)
    lost = [w for w in written if second.start_ns <= w[1] <= second.end_ns]
    assert got == [w for w in written if w not in lost] and lost  # only the damaged chunk is lost
    assert [d.offset for d in log.damage] == [second.offset] and "unreadable chunk" in str(log.damage[0])

    zeros = tmp_path / "zeros.mcap"  # what a power loss can leave on some file systems
    zeros.write_bytes(content[:second.offset] + bytes(len(content) - second.offset))
    log = DriveLog.open(zeros)
    assert _read_back(log) == [w for w in written if w[1] <= first.end_ns]
    assert log.damage[0].offset == second.offset and "zero-filled" in str(log.damage[0])


@pytest.mark.parametrize("content", [b"", b"PK\x03\x04 a zip", b"\x89MCAP0\r"])
def test_a_file_that_is_not_mcap_is_refused_at_byte_0(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "not.mcap"
    path.write_bytes(content)
    with pytest.raises(NotADriveLog) as info:
        DriveLog.open(path)
    assert info.value.offset == 0 and str(path) in str(info.value)


def test_writing_to_a_full_disk_is_a_typed_error(tmp_path: Path) -> None:
    """/dev/full answers every write with ENOSPC: the writer reports it as a RecordingWriteError."""
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full on this system")
    with pytest.raises(RecordingWriteError) as info:
        writer = DriveLogWriter(Path("/dev/full"), fsync=False)
        writer.write_json("k", b"1", 1)
        writer.close()
    assert info.value.errno == 28 and "ENOSPC" in str(info.value)


def test_rotated_names() -> None:
    first = Path("/data/drive.mcap")
    assert [rotated_path(first, i).name for i in range(3)] == ["drive.mcap", "drive_001.mcap", "drive_002.mcap"]


@pytest.mark.parametrize("flags", range(128))
def test_decoded_can_frames_are_what_python_can_builds(flags: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """`decode_can` fills the message's slots itself where python-can allows it: every attribute, for every
    flag combination, is what `can.Message(...)` gives, and the constructor path gives the same."""
    from daemon.recording import format as layout

    fields = {"is_extended_id": 1, "is_remote_frame": 2, "is_error_frame": 4, "is_fd": 8, "bitrate_switch": 16,
              "error_state_indicator": 32, "is_rx": 64}
    kwargs = {name: bool(flags & bit) for name, bit in fields.items()}
    record = encode_can(can.Message(timestamp=3.25, arbitration_id=0x1ABCDEF, dlc=5, data=b"\x01\x02\x03\x04\x05",
                                    **kwargs))
    expected = can.Message(timestamp=3.25, arbitration_id=0x1ABCDEF, dlc=5, channel="can7",
                           data=b"\x01\x02\x03\x04\x05", **kwargs)
    slots = [name for name in can.Message.__slots__ if name != "__weakref__"]
    for direct in (True, False):
        monkeypatch.setattr(layout, "_DIRECT", direct)
        back = decode_can(record, "can7")
        assert type(back) is can.Message
        assert [(getattr(back, name), type(getattr(back, name))) for name in slots] == [
            (getattr(expected, name), type(getattr(expected, name))) for name in slots]


def test_the_reader_gives_what_mcaps_own_reader_gives(tmp_path: Path) -> None:
    """Over several chunks, a window and a topic subset: the same messages in the same order as mcap's reader."""
    from mcap.reader import make_reader

    path = tmp_path / "drive.mcap"
    _write_session(path, count=600, chunk_interval_s=0.05)
    log = DriveLog.open(path, strict=True)
    assert len(log.files[0].chunks) > 5
    start, end = T0 + 101 * MS, T0 + 457 * MS
    topics = ["/can/can0", "/lidar/lms_left/rx"]
    ours = [(info.topic, m.log_time, m.publish_time, m.sequence, m.data)
            for info, m in log.records(start_ns=start, end_ns=end, topics=topics)]
    with open(path, "rb") as f:
        theirs = [(channel.topic, m.log_time, m.publish_time, m.sequence, m.data)
                  for _, channel, m in make_reader(f).iter_messages(topics=topics, starting_at=start, ending_before=end,
                                                                    log_time_order=True)]
    assert ours == theirs and len(ours) == 2 * (457 - 101) // 3
    decoded = list(log.messages(start_ns=start, end_ns=end, topics=topics))
    assert [(m.recv_ns, m.data if isinstance(m, LidarChunk) else encode_can(m.message)) for m in decoded] == [
        (t, data) for _, t, _, _, data in ours]


def test_records_that_do_not_fit_their_channel_are_counted_and_skipped(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "odd.mcap"
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start(profile="atlascar2")
        schema = writer.register_schema("x", "atlascar2.layout", b"")
        can_ok = writer.register_channel("/can/can0", "atlascar2.can", schema, {"bus": "can0"})
        no_bus = writer.register_channel("/can/other", "atlascar2.can", schema, {})
        no_sensor = writer.register_channel("/lidar/x/rx", "atlascar2.tcp", schema, {})
        unknown = writer.register_channel("/imu", "cdr", schema, {})
        good = encode_can(can.Message(arbitration_id=0x215, is_extended_id=False, data=bytes(8)))
        for i, (channel, data) in enumerate([(can_ok, good), (can_ok, b"short"), (no_bus, good),
                                             (no_sensor, b"bytes"), (unknown, b"\0\1"), (can_ok, good)]):
            writer.add_message(channel, log_time=T0 + i * MS, data=data, publish_time=T0 + i * MS)
        writer.finish()
    log = DriveLog.open(path)
    frames = list(log.messages())
    assert [(type(m), m.recv_ns) for m in frames] == [(CanFrame, T0), (CanFrame, T0 + 5 * MS)]
    assert log.bad_records == 4
    assert len(list(log.records())) == 6  # the raw records are all there


def _chunk_of(records: bytes) -> object:
    from mcap.records import Chunk

    return Chunk(compression="", data=records, message_start_time=0, message_end_time=0, uncompressed_crc=0,
                 uncompressed_size=len(records))


@settings(max_examples=200, deadline=None)
@given(messages=st.lists(st.tuples(st.integers(0, 3), st.integers(0, 2**32 - 1), st.integers(0, 2**64 - 1),
                                   st.binary(max_size=40)), max_size=12),
       cut=st.integers(0, 2000), garbage=st.binary(max_size=12))
def test_chunk_records_parse_as_mcap_parses_them(messages: list[tuple[int, int, int, bytes]], cut: int,
                                                 garbage: bytes) -> None:
    """A chunk's records, whole, cut anywhere or followed by garbage: the same messages, channels and schemas
    as mcap's own `breakup_chunk`, or a ValueError (never another exception)."""
    from mcap.data_stream import RecordBuilder
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import breakup_chunk

    from daemon.recording.reader import _as_rows, _chunk_messages

    builder = RecordBuilder()
    Schema(id=1, name="s", encoding="atlascar2.layout", data=b"layout").write(builder)
    Channel(id=2, topic="/can/can0", message_encoding="atlascar2.can", schema_id=1, metadata={"bus": "can0"}).write(
        builder)
    for channel_id, sequence, log_time, data in messages:
        Message(channel_id=channel_id, sequence=sequence, log_time=log_time, publish_time=log_time ^ 1,
                data=data).write(builder)
    whole = bytes(builder.end())
    for records in (whole, whole[:cut], whole + garbage):
        try:
            expected: object = _as_rows(breakup_chunk(_chunk_of(records), validate_crc=True))  # type: ignore[arg-type]
        except Exception:
            expected = "error"
        try:
            got: object = _chunk_messages(_chunk_of(records))  # type: ignore[arg-type]
        except ValueError:
            got = "error"
        if got != "error":  # mcap takes a record cut short as a shorter one: a cut is damage here
            assert got == expected
        assert records != whole or got == expected != "error"
