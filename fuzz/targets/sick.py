"""The SICK codecs: CoLa-A, CoLa-B and LD-MRS byte streams through the framer and every decoder.

Two kinds of target per protocol:
- `*-stream`: any bytes, fed in reads of a size the first byte picks. Everything that decodes must re-encode to
  the same bytes, or (where the wire has several spellings, as CoLa-A's numbers) to bytes that decode to the
  same message: what the decoder returns is what was sent.
- `*-splice`: the input is a script over real frames: which frames, and for each whether it goes whole, cut
  short, with a byte changed, with a corrupt length, or after garbage. The oracle knows what was sent: every
  whole frame comes out, as soon as its bytes are in, and nothing else does (a changed byte may pass only
  where the protocol has no checksum). This is the oracle that finds misdecodes (a cut frame and the next one
  taken for one message) and stalls (a corrupt length holding back the frames after it).
"""

from __future__ import annotations

import json
import struct
from collections.abc import Callable
from typing import Any

from daemon.commands.decode import json_default
from drivers.sick.drain import pending_frames
from drivers.sick.errors import ProtocolError
from drivers.sick.ldmrs import codec as L
from drivers.sick.lms import telegrams as T
from drivers.sick.lms.framing import COLA_B_MARKER, ColaAFramer, ColaBFramer, frame, make_framer
from drivers.sick.lms.scan import LmsScan
from fuzz import seeds
from fuzz.registry import expect, target

MAX_LEN = 16 * 1024
LDMRS_TOKENS = (L.MAGIC, b"\x00\x00\x22\x02", b"\x00\x00\x20\x30", b"\x00\x00\x20\x20", b"\x00\x00\x22\x21",
                b"\x00\x00\x20\x10", b"\x00\x2d", b"\xff\xff\xff\xff", b"\x00\x00\x00\x00")
COLA_TOKENS = (b"\x02", b"\x03", COLA_B_MARKER, b"sSN LMDscandata ", b"sRA ", b"sAN ", b"sFA ", b"sEA ", b"sWA ",
               b"DIST1", b"RSSI1", b"3F800000", b"\x3f\x80\x00\x00", b"\x00\x00\xff\xff", b"FFFFFFFF", b" 0 ")


def read_size(data: bytes) -> tuple[int, bytes]:
    """The read size the first byte picks (1 byte up to the whole input), and the rest of the input."""
    if not data:
        return 1, b""
    return (len(data) if data[0] == 255 else 1 + data[0] * 61), data[1:]


def drain(framer: Any, decode: Callable[[Any], Any], data: bytes) -> tuple[list[tuple[Any, Any]], int]:
    """Feed `data` in reads of the size its first byte picks; ((frame, message or None) per frame, errors)."""
    size, data = read_size(data)
    out: list[tuple[Any, Any]] = []
    errors = 0
    for start in range(0, len(data), size):
        framer.feed(data[start:start + size])
        frames, bad = pending(framer)
        errors += bad
        for got in frames:
            try:
                out.append((got, decode(got)))
            except ProtocolError:
                errors += 1
                out.append((got, None))
    return out, errors


def pending(framer: Any) -> tuple[list[Any], int]:
    """The frames the framer holds now, and how many FramingErrors it raised on the way."""
    frames, errors = pending_frames(framer)
    return frames, len(errors)


def printable(record: dict[str, Any]) -> str:
    """What `atlascar2 decode` prints of a record: it must serialise (finite numbers, no odd types)."""
    return json.dumps(record, default=json_default, allow_nan=True)


# --------------------------------------------------------------------------------------------- LD-MRS
def ldmrs_same(frame_: L.LdmrsFrame, message: Any) -> None:
    body = message.encode_body()
    if body == frame_.body:
        return
    again = L.decode_message(L.LdmrsFrame(frame_.data_type, body))
    first, second = message.to_dict(), again.to_dict()
    if isinstance(message, L.LdmrsScan) and message.dropped_points:  # trimmed zero records are not re-sent
        for key in ("declared_points", "dropped_points", "damage"):
            first.pop(key), second.pop(key)
    expect(first == second, f"LD-MRS {frame_.type_name} does not re-encode to what it decoded from")


@target("ldmrs-stream", seeds=lambda: seeds.ldmrs_streams(MAX_LEN), numba=True, max_len=MAX_LEN,
        dictionary=LDMRS_TOKENS)
def ldmrs_stream(data: bytes) -> int:
    """LD-MRS byte streams: framer, every message decoder, to_dict, and the round trip of what decodes."""
    frames, errors = drain(L.LdmrsFramer(), L.decode_message, data)
    for frame_, message in frames:
        if message is not None:
            printable(message.to_dict())
            ldmrs_same(frame_, message)
    return errors


# --------------------------------------------------------------------------------------------- CoLa
def cola_same(payload: bytes, message: Any, framing: str) -> None:
    again = T.encode_payload(message, framing)  # type: ignore[arg-type]
    if again == payload:
        return
    second = T.decode_telegram(again, framing)  # type: ignore[arg-type]
    first_dict = message.to_dict(True) if isinstance(message, LmsScan) else message.to_dict()
    second_dict = second.to_dict(True) if isinstance(second, LmsScan) else second.to_dict()
    expect(json.loads(printable(first_dict)) == json.loads(printable(second_dict)),
           f"{framing} {first_dict.get('type')} re-encodes to bytes that decode differently")


def cola_stream(framing: str, data: bytes) -> int:
    def decode(got: Any) -> Any:
        return T.decode_telegram(got.payload, framing)  # type: ignore[arg-type]

    frames, errors = drain(make_framer(framing), decode, data)  # type: ignore[arg-type]
    for got, message in frames:
        if message is not None:
            printable(message.to_dict(True) if isinstance(message, LmsScan) else message.to_dict())
            cola_same(got.payload, message, framing)
    return errors


@target("cola-a-stream", seeds=lambda: seeds.cola_streams("cola-a", MAX_LEN), numba=True, max_len=MAX_LEN,
        dictionary=COLA_TOKENS)
def cola_a_stream(data: bytes) -> int:
    """CoLa-A byte streams: framer, telegram and scan decoders, and the round trip of what decodes."""
    return cola_stream("cola-a", data)


@target("cola-b-stream", seeds=lambda: seeds.cola_streams("cola-b", MAX_LEN), numba=True, max_len=MAX_LEN,
        dictionary=COLA_TOKENS)
def cola_b_stream(data: bytes) -> int:
    """CoLa-B byte streams: framer, telegram and scan decoders, and the round trip of what decodes."""
    return cola_stream("cola-b", data)


# ------------------------------------------------------------------------------------------- splices
class Script:
    """Reads choices from fuzz bytes (each choice one byte; zeros once the bytes run out)."""

    def __init__(self, data: bytes) -> None:
        self.data, self.pos = data, 0

    def byte(self) -> int:
        value = self.data[self.pos] if self.pos < len(self.data) else 0
        self.pos += 1
        return value

    def below(self, n: int) -> int:
        return (self.byte() << 8 | self.byte()) % n if n > 1 else 0

    @property
    def done(self) -> bool:
        return self.pos >= len(self.data)


def splice(data: bytes, pool: list[bytes], *, header: int, length_at: int | None, guarded: bool,
           marker_bytes: bytes, make: Callable[[], Any], wire_of: Callable[[Any], bytes]) -> int:
    """Build a stream of pool frames, each whole or damaged as the script says, feed it piece by piece and check:
    every whole frame comes out as soon as it is in, in order; anything else that comes out starts where a
    damaged frame starts and takes no byte of a whole one (a protocol without a checksum cannot tell a cut frame
    and the garbage after it from a frame; none may swallow the frame after it); with `guarded` (a checksum),
    a frame with a changed byte never comes out."""
    script = Script(data)
    pieces: list[tuple[bytes, str]] = []  # (bytes, "whole" | "damaged" | "changed" | "garbage")
    for _ in range(12):
        if script.done:
            break
        wire = pool[script.below(len(pool))]
        op = script.byte() % 5
        if op == 1:  # cut short (the rest never sent)
            pieces.append((wire[:script.below(len(wire))], "damaged"))
        elif op == 2 and len(wire) > header + 1:  # one byte of the body changed
            at = header + script.below(len(wire) - header - 1)
            choices = [b for b in range(256) if b != wire[at] and b not in marker_bytes]
            pieces.append((wire[:at] + bytes([choices[script.byte() % len(choices)]]) + wire[at + 1:], "changed"))
        elif op == 3 and length_at is not None:  # the length field claims more than there is
            grown = bytearray(wire)
            (size,) = struct.unpack_from(">I", grown, length_at)
            struct.pack_into(">I", grown, length_at, size + 1 + script.below(60_000))
            pieces.append((bytes(grown), "damaged"))
        elif op == 4:  # garbage before a whole frame (no byte that could begin a frame)
            junk = bytes(b for b in script.data[script.pos:script.pos + script.byte() % 40] if b not in marker_bytes)
            script.pos += len(junk)
            pieces += [(junk, "garbage"), (wire, "whole")]
        else:
            pieces.append((wire, "whole"))
    stream = b"".join(piece for piece, _ in pieces)
    starts, offset = [], 0
    for piece, _ in pieces:
        starts.append(offset)
        offset += len(piece)
    wholes = [(start, start + len(piece)) for (piece, kind), start in zip(pieces, starts) if kind == "whole"]

    def explained(got: bytes) -> bool:
        for (piece, kind), start in zip(pieces, starts):
            end = start + len(got)
            if kind in ("damaged", "changed") and stream[start:end] == got \
                    and not any(s < end and start < e for s, e in wholes) \
                    and not (guarded and kind == "changed" and got == piece):
                return True
        return False

    framer = make()
    out: list[bytes] = []
    expected: list[bytes] = []
    errors = 0
    for piece, kind in pieces:
        framer.feed(piece)
        if kind == "whole":
            expected.append(piece)
        frames, bad = pending(framer)
        errors += bad
        for got in frames:
            wire = wire_of(got)
            if len(out) < len(expected) and wire == expected[len(out)]:
                out.append(wire)
            else:
                expect(explained(wire), f"a {len(wire)}-byte frame came out that was never sent whole, or took "
                                        "bytes of one that was")
        expect(out == expected, f"{len(expected) - len(out)} whole frame(s) held back or lost")
    return errors


# The splice pools are the emulators' frames only (the real captures seed the stream targets): a script in
# tests/fuzz_corpus then means the same stream on every machine, with or without ../shared/data.
def _ldmrs_pool() -> list[bytes]:
    return _varied([f for f in seeds.ldmrs_frames(real=False) if len(f) < 8192], lambda f: f[14:16], 2)


def _cola_pool(framing: str) -> list[bytes]:
    payloads = _varied([p for p in seeds.cola_payloads(framing, real=False) if len(p) < 6000],
                       lambda p: b" ".join(p.split(b" ", 2)[:2])[:16], 1)
    return [frame(p, framing) for p in payloads]  # type: ignore[arg-type]


def _varied(frames: list[bytes], kind: Callable[[bytes], bytes], each: int) -> list[bytes]:
    """At most `each` frames of every kind (data type, telegram name), in their order: scans, replies, errors."""
    counts: dict[bytes, int] = {}
    out = []
    for item in frames:
        key = kind(item)
        if counts.get(key, 0) < each:
            counts[key] = counts.get(key, 0) + 1
            out.append(item)
    return out


_POOLS: dict[str, list[bytes]] = {}


def pool(name: str) -> list[bytes]:
    if name not in _POOLS:
        _POOLS[name] = _ldmrs_pool() if name == "ldmrs" else _cola_pool(name)
    return _POOLS[name]


SPLICE_SEEDS = [bytes([i, 0, j]) * 4 for i in range(4) for j in range(5)]


@target("ldmrs-splice", seeds=lambda: SPLICE_SEEDS, max_len=256)
def ldmrs_splice(data: bytes) -> int:
    """LD-MRS streams of real frames, whole, cut, changed, with grown sizes or after garbage: no misdecode, no stall."""
    return splice(data, pool("ldmrs"), header=L.HEADER_SIZE, length_at=8, guarded=False, marker_bytes=L.MAGIC[:1],
           make=L.LdmrsFramer, wire_of=lambda f: f.encode())


@target("cola-b-splice", seeds=lambda: SPLICE_SEEDS, max_len=256)
def cola_b_splice(data: bytes) -> int:
    """CoLa-B streams of real telegrams, whole, cut, changed, with corrupt lengths or after garbage."""
    return splice(data, pool("cola-b"), header=8, length_at=4, guarded=True, marker_bytes=b"\x02",
           make=ColaBFramer, wire_of=lambda f: frame(f.payload, "cola-b"))


@target("cola-a-splice", seeds=lambda: SPLICE_SEEDS, max_len=256)
def cola_a_splice(data: bytes) -> int:
    """CoLa-A streams of real telegrams, whole, cut, changed or after garbage."""
    return splice(data, pool("cola-a"), header=4, length_at=None, guarded=False, marker_bytes=b"\x02\x03",
           make=ColaAFramer, wire_of=lambda f: frame(f.payload, "cola-a"))
