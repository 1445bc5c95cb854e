"""Defect classes the fuzz campaign found in the three SICK framers (issue 11), each as a property.

1. A frame cut short and followed by a real one must never come out as a message (LD-MRS: a frame cut after 16
   header bytes became an error/warning message with invented bits, and swallowed the next scan).
2. A length field is never trusted over where the next telegram starts (CoLa-B: a length corrupted to 60,000
   held every later scan back for about a second).
3. Garbage costs one error per run, never one per byte (64 KiB of 0x02 gave 65,535 CoLa-A errors).
"""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.sick.drain import pending_frames
from drivers.sick.ldmrs.codec import (
    DATA_TYPE_SCAN,
    LdmrsErrorWarning,
    LdmrsFrame,
    LdmrsFramer,
    encode_message,
    make_scan_body,
)
from drivers.sick.ldmrs.framing import MAGIC
from drivers.sick.ldmrs.synthetic import synthetic_scan_body
from drivers.sick.lms.framing import ColaAFramer, ColaBFramer, frame
from drivers.sick.lms.scan import make_scan_telegram
from drivers.sick.lms.telegrams import RawTelegram, SetAccessMode, encode_payload

SETTINGS = settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
Framer = LdmrsFramer | ColaAFramer | ColaBFramer


def drain(framer: Framer) -> tuple[list[bytes], int]:
    """(every frame as bytes on the wire or payload, errors) for what the framer holds now."""
    frames, errors = pending_frames(framer)
    return [f.encode() if isinstance(f, LdmrsFrame) else f.payload for f in frames], len(errors)


def ldmrs_frames() -> list[bytes]:
    """Two error/warning messages (small bodies) and two scans, as on the wire."""
    scan = make_scan_body(scan_number=7, layer=np.array([0, 1, 2, 3]), angle_ticks=np.array([900, 300, -300, -900]),
                          distance_cm=np.array([1200, 1300, 1400, 1500]))
    return [encode_message(LdmrsErrorWarning(0x0001, 0x0002, 0x0004, 0x0008), ntp=5 << 32),
            encode_message(LdmrsErrorWarning(0, 0, 0, 0)),
            LdmrsFrame(DATA_TYPE_SCAN, scan, ntp=9 << 32).encode(),
            LdmrsFrame(DATA_TYPE_SCAN, synthetic_scan_body(3), ntp=10 << 32).encode()]


LDMRS = ldmrs_frames()
COLA_PAYLOADS = {
    "cola-a": [encode_payload(SetAccessMode(), "cola-a"), encode_payload(make_scan_telegram([1.0, 2.0, 3.0] * 20),
                                                                          "cola-a")],
    "cola-b": [encode_payload(SetAccessMode(), "cola-b"), encode_payload(make_scan_telegram([1.0, 2.0, 3.0] * 20),
                                                                          "cola-b"),
               encode_payload(RawTelegram("LIDoutputstate", "sSN", bytes(20)), "cola-b")],
}


# ------------------------------------------------------------------------------ 1. cut frames
def check_cut_at_every_offset(frames: list[bytes], make: type[Framer], whole: list[bytes]) -> None:
    """frames[i] cut at every offset, then whole frames[j]: out comes frames[j] and nothing else."""
    for first in frames:
        for second, expected in zip(frames, whole):
            for cut in range(len(first)):
                framer = make()
                framer.feed(first[:cut] + second)
                out, _ = drain(framer)
                assert out == [expected], f"cut at {cut} of a {len(first)}-byte frame gave {len(out)} frames"


def test_ldmrs_frame_cut_anywhere_never_becomes_a_message() -> None:
    check_cut_at_every_offset(LDMRS, LdmrsFramer, LDMRS)


def test_ldmrs_frame_cut_after_16_header_bytes_keeps_the_next_scan() -> None:
    """The case found: the next magic inside the header (bytes 16..23) was not looked for."""
    error, scan = LDMRS[0], LDMRS[2]
    framer = LdmrsFramer()
    framer.feed(error[:16] + scan)
    assert drain(framer) == ([scan], 1)


@pytest.mark.parametrize("framing", ["cola-a", "cola-b"])
def test_cola_telegram_cut_anywhere_never_becomes_a_message(framing: str) -> None:
    wires = [frame(p, framing) for p in COLA_PAYLOADS[framing]]  # type: ignore[arg-type]
    check_cut_at_every_offset(wires, ColaAFramer if framing == "cola-a" else ColaBFramer, COLA_PAYLOADS[framing])


@pytest.mark.shared_data
def test_real_ldmrs_frames_cut_at_every_offset(shared_data) -> None:  # type: ignore[no-untyped-def]
    lines = [bytes.fromhex(line) for line in shared_data("sick/ldmrs_20120921-200352.hexlog").read_text().split()]
    scans = [line for line in lines[1:] if line[14:16] == b"\x22\x02"][:2]
    errors = [line for line in lines if line[14:16] == b"\x20\x30"][:2]
    check_cut_at_every_offset(scans[:1] + errors, LdmrsFramer, scans[:1] + errors)


@SETTINGS
@given(st.integers(0, 3), st.integers(0, 3), st.data())
def test_ldmrs_cut_plus_next_gives_the_next_only(i: int, j: int, data: st.DataObject) -> None:
    first, second = LDMRS[i], LDMRS[j]
    cut = data.draw(st.integers(0, len(first) - 1))
    split = data.draw(st.integers(0, cut + len(second)))
    stream = first[:cut] + second
    framer = LdmrsFramer()
    out: list[bytes] = []
    for chunk in (stream[:split], stream[split:]):
        framer.feed(chunk)
        out += drain(framer)[0]
    # Split right at the declared end of the cut frame, the framer cannot yet see the next magic across it
    # when fewer than four bytes follow: then at most that one frame is lost, never a wrong one let through.
    assert all(frame_ == second for frame_ in out)


# ---------------------------------------------------------------- 2. a length is checked, not trusted
@SETTINGS
@given(st.integers(0, 64 * 1024), st.integers(1, 5))
def test_cola_b_corrupt_length_delays_no_later_telegram(length: int, following: int) -> None:
    scan = COLA_PAYLOADS["cola-b"][1]
    good = frame(scan, "cola-b")
    bad = bytearray(good)
    bad[4:8] = struct.pack(">I", length)
    framer = ColaBFramer()
    framer.feed(bytes(bad))
    drain(framer)
    for n in range(following):
        framer.feed(good)
        out, _ = drain(framer)
        # Every good telegram comes out as soon as its bytes are in (the corrupt one may too, if its length
        # happened to be right), never held back for the bytes a corrupt length claims.
        assert out[-1:] == [scan], f"telegram {n + 1} after the corrupt length is held back"


def test_cola_b_length_of_60000_releases_the_next_scan_at_once() -> None:
    scan = COLA_PAYLOADS["cola-b"][1]
    bad = bytearray(frame(scan, "cola-b"))
    bad[4:8] = struct.pack(">I", 60_000)
    framer = ColaBFramer()
    framer.feed(bytes(bad))
    assert drain(framer) == ([], 0)  # nothing to judge it by yet
    framer.feed(frame(scan, "cola-b"))
    assert drain(framer) == ([scan], 1)


# ---------------------------------------------------------------- 3. one error per garbage run
GARBAGE_UNITS = [b"\x02", b"\x02\x03", b"\x02s", b"\x02\x02\x02\x02", b"\xaf\xfe\xc0\xc2",
                 b"\x02\x02\x02\x02\x00\x00\xff\x00sRA", b"\x02sRA x\x02", b"\xaf\xfe\xc0\xc2\xff\xff\xff\xff"]


@SETTINGS
@given(st.one_of(st.sampled_from(GARBAGE_UNITS), st.binary(min_size=1, max_size=12)), st.integers(1, 4),
       st.sampled_from(["ldmrs", "cola-a", "cola-b"]))
def test_a_garbage_run_costs_few_errors_whatever_its_length(unit: bytes, chunks: int, kind: str) -> None:
    """Errors grow with the reads, not with the bytes: 64 KiB of one repeated unit, fed in `chunks` reads."""
    garbage = unit * (65536 // len(unit))
    framer: Framer = LdmrsFramer() if kind == "ldmrs" else (ColaAFramer() if kind == "cola-a" else ColaBFramer())
    errors = frames = 0
    step = -(-len(garbage) // chunks)
    for start in range(0, len(garbage), step):
        framer.feed(garbage[start:start + step])
        out, bad = drain(framer)
        errors += bad
        frames += len(out)
    assert errors <= 2 * chunks + 1, f"{errors} errors for {len(garbage)} bytes of {unit!r} in {chunks} reads"


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from([b"\xaf", b"\xaf\xfe", b"\xaf\xfe\xc0", b"\x00", b"\xc2"]), max_size=60),
       st.none() | st.integers(0, 60), st.integers(1, 4))
def test_ldmrs_magic_in_a_body_full_of_its_first_bytes_is_always_found(units: list[bytes], at: int | None,
                                                                          split: int) -> None:
    """The in-place magic search (byte candidates first, the plain search after 16 of them) finds a magic in a
    body exactly when one is there, wherever the stream is split."""
    body = bytearray(b"".join(units))
    if at is not None:
        body[min(at, len(body)):min(at, len(body))] = MAGIC
    truncated = MAGIC in body
    frames, errors = [], []
    stream = LdmrsFrame(0x2202, bytes(body)).encode() + LdmrsFrame(0x2030, bytes(32)).encode()
    framer = LdmrsFramer()
    step = max(1, len(stream) // split)
    for begin in range(0, len(stream), step):
        framer.feed(stream[begin:begin + step])
        got, bad = pending_frames(framer)
        frames += got
        errors += bad
    assert bool(errors) == truncated and frames[-1].data_type == 0x2030  # the next frame always survives
    if truncated:
        assert all(f.data_type != 0x2202 for f in frames)
    else:
        assert [(f.data_type, f.body) for f in frames] == [(0x2202, bytes(body)), (0x2030, bytes(32))]
