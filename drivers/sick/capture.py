"""Readers for captured sensor byte streams, as chunks of bytes in capture order.

Formats (`read_capture_chunks(path, fmt)`):
- `raw`: the bytes of a TCP stream as received (`nc host 2112 > file`, Wireshark "follow TCP stream" raw);
- `hex`: hexadecimal text, one chunk per line (`AFFEC0C2...`, `02:02:02:02:...`; spaces, colons allowed);
- `wireshark-json`: a JSON list of packets, each with `_source.layers.tcp["tcp.payload"]` as colon hex and
  `tcp.time_relative` (Wireshark's JSON export, as in `lms111_colab_20210302.json`);
- `text`: CoLa-A telegrams without STX/ETX, one per line (`sSN LMDscandata 1 1 ...`): each line is framed.
`detect_format(path)` picks one from the file's first bytes. Each chunk comes with its capture time in s, or
None where the format has none.
"""

from __future__ import annotations

import codecs
import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Literal

from daemon.core.limits import MAX_JSON_PACKET_BYTES, LimitError, json_constant, json_int
from drivers.sick.errors import ProtocolError

InputFormat = Literal["raw", "hex", "wireshark-json", "text"]
INPUT_FORMATS: tuple[str, ...] = ("raw", "hex", "wireshark-json", "text")
CHUNK = 65536
_HEX = frozenset(b"0123456789abcdefABCDEF:\t\r\n ")


class CaptureError(ProtocolError):
    """A capture file that cannot be read in the format asked for."""


def detect_format(path: Path) -> InputFormat:
    with open(path, "rb") as f:
        head = f.read(4096)
    stripped = head.lstrip()
    if stripped[:1] in (b"[", b"{"):
        return "wireshark-json"
    if head and set(head) <= _HEX:
        return "hex"
    if stripped[:1] == b"s" and all(32 <= b < 127 or b in (9, 10, 13) for b in head):
        return "text"
    return "raw"


def read_capture_chunks(path: Path, fmt: InputFormat | str) -> Iterator[tuple[float | None, bytes]]:
    """(capture time s or None, bytes) in order; CaptureError for a file that is not in `fmt`.

    Every format is streamed: memory stays within a few read sizes (`CHUNK`) whatever the file's size, even for a
    hex or text line of megabytes and for a Wireshark export (read packet by packet)."""
    if fmt == "raw":
        with open(path, "rb") as f:
            while chunk := f.read(CHUNK):
                yield None, chunk
    elif fmt == "hex":
        yield from _hex_lines(path)
    elif fmt == "text":
        with open(path, "rb") as f:
            start = True  # at the start of a line
            while piece := f.readline(CHUNK):
                end = piece.endswith(b"\n")
                text = piece.rstrip(b"\r\n") if end else piece
                if start and not text and end:
                    continue
                yield None, (b"\x02" if start else b"") + text + (b"\x03" if end else b"")
                start = end
            if not start:
                yield None, b"\x03"
    elif fmt == "wireshark-json":
        yield from _wireshark_json(path)
    else:
        raise ValueError(f"unknown capture format {fmt!r}: expected one of {', '.join(INPUT_FORMATS)}")


def _hex_lines(path: Path) -> Iterator[tuple[float | None, bytes]]:
    """One chunk per line; a line longer than CHUNK comes in pieces (an odd digit carried to the next)."""
    with open(path, "rb") as f:
        number, carry = 1, b""
        while piece := f.readline(CHUNK):
            end = piece.endswith(b"\n")
            digits = carry + piece.translate(None, b": \t\r\n")
            carry = b""
            if len(digits) % 2:
                if end:
                    raise CaptureError(f"{path}:{number}: an odd number of hexadecimal digits")
                digits, carry = digits[:-1], digits[-1:]
            if digits:
                try:
                    yield None, bytes.fromhex(digits.decode("ascii"))
                except (ValueError, UnicodeDecodeError):
                    raise CaptureError(f"{path}:{number}: not hexadecimal text") from None
            if end:
                number += 1
        if carry:
            raise CaptureError(f"{path}:{number}: an odd number of hexadecimal digits")


def _wireshark_json(path: Path) -> Iterator[tuple[float | None, bytes]]:
    """The TCP payloads of a Wireshark JSON export (a list of packets), read one packet at a time."""
    for index, packet in enumerate(_json_list_items(path)):
        tcp = _field(_field(_field(packet, "_source"), "layers"), "tcp")
        if not isinstance(tcp, dict):
            continue  # not a TCP packet
        payload = tcp.get("tcp.payload")
        if not payload:
            continue
        if not isinstance(payload, str):
            raise CaptureError(f"{path}: packet {index}: tcp.payload is a {type(payload).__name__}, not colon hex")
        try:
            data = bytes.fromhex(payload.replace(":", ""))
        except ValueError:
            raise CaptureError(f"{path}: packet {index}: tcp.payload is not colon-separated hex") from None
        yield _packet_time(path, index, tcp), data


def _field(value: Any, key: str) -> Any:
    return value.get(key) if isinstance(value, dict) else None


def _packet_time(path: Path, index: int, tcp: dict[str, Any]) -> float | None:
    stamp = _field(tcp.get("Timestamps"), "tcp.time_relative")
    if stamp is None:
        return None
    if isinstance(stamp, bool) or not isinstance(stamp, (str, int, float)):
        raise CaptureError(f"{path}: packet {index}: tcp.time_relative is a {type(stamp).__name__}, not a number")
    try:
        time_s = float(stamp)
    except ValueError:
        return None  # Wireshark writes what it has; an unreadable stamp is no stamp
    if not math.isfinite(time_s):
        raise CaptureError(f"{path}: packet {index}: tcp.time_relative {stamp!r} is not a finite time")
    return time_s


def _json_list_items(path: Path) -> Iterator[Any]:
    """The items of the JSON list in `path`, parsed one by one from a sliding window (never the whole file).
    Each item is held to the limits of docs/limits.md: MAX_JSON_PACKET_BYTES, integer digits, no NaN."""
    decoder = json.JSONDecoder(parse_int=json_int, parse_constant=json_constant)
    text, pos, eof, started = "", 0, False, False
    utf8 = codecs.getincrementaldecoder("utf-8")()
    with open(path, "rb") as f:
        def more() -> bool:
            nonlocal text, pos
            data = f.read(max(CHUNK, len(text) - pos))  # doubling: a long item is parsed O(1) times
            try:
                text = text[pos:] + utf8.decode(data, final=not data)
            except UnicodeDecodeError as exc:
                raise CaptureError(f"{path}: not a JSON capture: {exc}") from None
            pos = 0
            return bool(data)

        while True:
            while pos < len(text) and text[pos] in " \t\r\n":
                pos += 1
            if pos >= len(text):
                if eof:
                    raise CaptureError(f"{path}: not a JSON capture: it ends before its list does")
                eof = not more()
                continue
            if not started:
                if text[pos] != "[":
                    raise CaptureError(f"{path}: a Wireshark JSON export is a list of packets")
                started, pos = True, pos + 1
                continue
            if text[pos] == "]":
                return
            if text[pos] == ",":
                pos += 1
                continue
            try:
                item, end = decoder.raw_decode(text, pos)
                if end == len(text) and not eof:
                    raise ValueError("an item may go on in the next read")
            except (ValueError, RecursionError) as exc:
                if isinstance(exc, (LimitError, RecursionError)):
                    what = "nested too deep" if isinstance(exc, RecursionError) else str(exc)
                    raise CaptureError(f"{path}: not a JSON capture: {what}") from None
                if eof:
                    raise CaptureError(f"{path}: not a JSON capture: {exc}") from None
                if len(text) - pos > MAX_JSON_PACKET_BYTES:
                    raise CaptureError(f"{path}: a packet of more than {MAX_JSON_PACKET_BYTES:,} bytes of JSON, "
                                       "or not a JSON capture") from None
                eof = not more()
                continue
            pos = end
            yield item
