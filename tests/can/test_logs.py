"""CAN logs in python-can's formats: what is written reads back, and bad files give a clear error."""

from __future__ import annotations

import itertools
import re
import time
from collections.abc import Callable, Iterable
from pathlib import Path

import can
import pytest

from drivers.obd2.logs import FORMATS, CanLogError, LogRecorder, read_log, write_log

FRAMES = [can.Message(arbitration_id=i, data=bytes([i & 0xFF] * (i % 9)), is_extended_id=False,
                      timestamp=1_700_000_000.0 + k * 0.001234)
          for k, i in enumerate((0x236, 0x418, 0x210, 0x7E8, 0x101, 0x7FF))]


@pytest.mark.parametrize("suffix", sorted(FORMATS))
def test_written_frames_read_back(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"bus{suffix}"
    assert write_log(path, FRAMES) == len(FRAMES)
    back = list(read_log(path))
    assert [(m.arbitration_id, bytes(m.data), m.is_extended_id) for m in back] == \
           [(m.arbitration_id, bytes(m.data), False) for m in FRAMES]
    gaps = [b.timestamp - a.timestamp for a, b in itertools.pairwise(back)]
    assert gaps == pytest.approx([b.timestamp - a.timestamp for a, b in itertools.pairwise(FRAMES)], abs=2e-5)


@pytest.mark.shared_data
def test_the_real_capture_survives_a_format_round_trip(tmp_path: Path, shared_data: Callable[[str], Path]) -> None:
    frames = list(itertools.islice(read_log(shared_data("can/imiev_parked_candump.log")), 2000))
    path = tmp_path / "capture.blf"
    write_log(path, frames)
    def pairs(messages: Iterable[can.Message]) -> list[tuple[int, bytes]]:
        return [(m.arbitration_id, bytes(m.data)) for m in messages]

    assert pairs(read_log(path)) == pairs(frames)


def test_unsupported_missing_and_broken_files(tmp_path: Path) -> None:
    with pytest.raises(CanLogError, match=re.escape("unsupported CAN log format '.pcap'")):
        list(read_log(tmp_path / "x.pcap"))
    with pytest.raises(CanLogError, match="no such CAN log"):
        list(read_log(tmp_path / "x.log"))
    garbage = tmp_path / "garbage.blf"
    garbage.write_bytes(b"\x00\xffnot a blf file" * 10)
    with pytest.raises(CanLogError, match=re.escape("garbage.blf")):
        list(read_log(garbage))


def test_a_recorder_on_a_notifier_writes_the_bus(tmp_path: Path) -> None:
    path = tmp_path / "recorded.log"
    with can.Bus(interface="virtual", channel="logs-test") as rx, \
            can.Bus(interface="virtual", channel="logs-test") as tx:
        recorder = LogRecorder(path)
        notifier = can.Notifier(rx, [recorder], timeout=0.05)
        for msg in FRAMES:
            tx.send(msg)
        for _ in range(500):
            if recorder.count == len(FRAMES):
                break
            time.sleep(0.01)
        notifier.stop()
    assert [m.arbitration_id for m in read_log(path)] == [m.arbitration_id for m in FRAMES]
