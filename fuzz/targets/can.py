"""The vehicle bus: CAN log files in every format through `can-dump --log`'s path, the broadcast decoder, the
OBD-II codec."""

from __future__ import annotations

import contextlib
import json
import math
import tempfile
from functools import cache
from pathlib import Path
from typing import Any

from daemon.commands.can_dump import GAP_LINES, GAP_S, dump_log, summarize
from daemon.core.config import AppConfig
from drivers.obd2 import codec
from drivers.obd2.broadcast import BroadcastDecoder
from drivers.obd2.dbc import load_dbc
from drivers.obd2.errors import CanDriverError, ObdFrameError
from drivers.obd2.logs import FORMATS
from fuzz import seeds
from fuzz.registry import expect, target

MAX_LEN = 16 * 1024
EVERY_S = 0.1
_TMP = Path(tempfile.mkdtemp(prefix="atlascar2-fuzz-can-"))


class _Discard:
    """Where the printed state goes: lines counted, not kept."""

    def __init__(self) -> None:
        self.lines = 0

    def write(self, text: str) -> int:
        self.lines += text.count("\n")
        return len(text)


@cache
def _db() -> Any:
    return load_dbc(None)


@cache
def _config() -> AppConfig:
    return AppConfig()


def can_log(suffix: str, data: bytes) -> int:
    """Write `data` as a log file of this format and dump it as `can-dump --log FILE --json` does."""
    path = _TMP / f"input{suffix}"
    path.write_bytes(data)
    out = _Discard()
    replay, error = dump_log(str(path), _db(), _config(), EVERY_S, True, out)
    json.dumps({"summary": summarize(replay, _db(), error)}, allow_nan=False)
    # What is printed grows with the frames, never with the log's time span alone (a long silence is one note).
    per_frame = math.ceil(max(GAP_S, GAP_LINES * EVERY_S) / EVERY_S) + 2
    expect(out.lines <= per_frame * (replay.frames + 1), f"{out.lines:,} lines printed for {replay.frames} frames")
    return int(error is not None) + replay.listener.bad_frames + replay.bad_timestamps


def _register(suffix: str) -> None:
    name = f"can-log-{suffix.lstrip('.')}"

    def run(data: bytes) -> int:
        return can_log(suffix, data)

    run.__doc__ = f"CAN logs in {FORMATS[suffix]} format ({suffix}) through `can-dump --log`: reader and replay."
    target(name, seeds=lambda: seeds.can_logs(suffix, MAX_LEN), max_len=MAX_LEN,
           dictionary=(b"can0", b"#", b"R", b"(", b")", b"LOGG", b"LOBJ", b"nan", b"inf", b"1e308", b"  Rx  ",
                       b"0x236", b"236#"))(run)


for _suffix in FORMATS:
    _register(_suffix)


@target("can-broadcast", seeds=lambda: [bytes.fromhex("0236 08 00112233445566 77") * 3, bytes(30)], max_len=4096)
def can_broadcast(data: bytes) -> int:
    """Broadcast frames (id, length, bytes) through the DBC decoder with its 0x236 counter and CRC checks."""
    decoder = BroadcastDecoder(_db())
    ids = sorted(decoder.frame_ids)
    pos, recv_ns, errors = 0, 0, 0
    while pos + 3 <= len(data):
        frame_id = ids[data[pos] % len(ids)] if data[pos + 1] & 0x80 == 0 else (data[pos] << 8 | data[pos + 1]) & 0x7FF
        size = data[pos + 2] % 9
        payload = data[pos + 3:pos + 3 + size]
        pos += 3 + size
        recv_ns += 1_000_000
        try:
            sample = decoder.feed(frame_id, payload, recv_ns)
        except CanDriverError:
            errors += 1
            continue
        if sample is not None:
            json.dumps(sample.signals, allow_nan=False)
    return errors


@target("obd2-codec", seeds=lambda: [bytes.fromhex("e8 03 41 0d 32"), bytes.fromhex("e8 10 14 49 02 01 31 32 33"),
                                     bytes.fromhex("e9 07 41 00 be 1f a8 13 00"), bytes.fromhex("ef 03 7f 01 78")],
        max_len=512)
def obd2_codec(data: bytes) -> int:
    """OBD-II frames from the ECUs (0x7E8..0x7EF): ISO-TP classification, response parsing and PID values, and
    the round trip of a parsed positive response through the encoder."""
    if not data:
        return 0
    ecu = 0x7E0 + (data[0] & 0x0F)
    try:
        frame = codec.decode_frame(ecu, data[1:9])
        if not isinstance(frame, codec.SingleFrame):
            return 0
        response = codec.parse_payload(ecu, frame.payload)
    except ObdFrameError:
        return 1
    if isinstance(response, codec.PositiveResponse):
        for pid in response.data:
            with contextlib.suppress(ObdFrameError):
                response.value(pid)
        again = codec.parse_payload(ecu, codec.encode_positive(response.service, response.data.items()))
        expect(isinstance(again, codec.PositiveResponse) and again.data == response.data,
               "a positive response does not re-encode to what it decoded from")
    return 0
