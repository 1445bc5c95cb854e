"""`atlascar2 decode FILE`: decode a captured SICK byte stream, one JSON object per telegram.

    atlascar2 decode capture.bin                                  # raw TCP stream, protocol detected
    atlascar2 decode lms.json --input wireshark-json --no-values  # Wireshark JSON export, headers only
    atlascar2 decode ldmrs.hexlog --protocol ldmrs | jq .type
    atlascar2 decode car.pcapng --config config/atlascar2.yaml      # each TCP stream with its sensor's protocol

Every telegram becomes one line of JSON: `index`, `protocol`, `time_s` (capture time, where the input has
one), `skipped_bytes` (garbage before it), then the message's own fields (`LmsScan`: every header field,
channel metadata and values, ranges in m and validity; LD-MRS: header and body fields). A telegram that cannot
be framed or decoded becomes `{"index": .., "error": .., "error_type": ..}` and decoding goes on. The last line
is `{"summary": {...}}` with counts per message type, errors per kind and skipped bytes. Exit status 0, or 1
with `--strict` when there was any error; 2 when the file cannot be read (when it goes bad part way, after
the telegrams before that point and a summary with `input_error`). The file is streamed, never read whole.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from daemon.core.limits import MAX_RANGE_LIMIT_M, number_arg

PROTOCOLS = ("auto", "cola-a", "cola-b", "ldmrs")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "decode", help="decode a captured SICK byte stream (CoLa-A, CoLa-B, LD-MRS) to JSON lines",
        description="Decode FILE, a byte stream as captured from a SICK sensor's TCP connection (telegrams "
                    "back to back, any junk between them), and print one JSON object per telegram, then a "
                    "summary line. See docs/sick.md.")
    parser.add_argument("file", help="capture file")
    parser.add_argument("--protocol", "-p", choices=PROTOCOLS, default="auto",
                        help="wire protocol (default: detected from the first start markers)")
    parser.add_argument("--input", "-i", choices=("auto", "raw", "hex", "wireshark-json", "text", "pcap"),
                        default="auto", help="file format: raw bytes, hex text (one chunk per line), a "
                        "Wireshark JSON export, CoLa-A telegrams as text lines without STX/ETX, or a pcap / "
                        "pcapng capture (TCP streams reassembled; default: detected)")
    parser.add_argument("--config", "-c", help="pcap: name each TCP stream's sensor and protocol by its address "
                        "and port from this configuration")
    parser.add_argument("--sensor", "-s", action="append", default=[], metavar="NAME=HOST:PORT",
                        help="pcap: map a stream to a sensor by address and port (repeatable)")
    parser.add_argument("--no-values", action="store_true",
                        help="leave out the per-beam values (headers and channel metadata only)")
    parser.add_argument("--min-range", type=number_arg(0.0, MAX_RANGE_LIMIT_M), default=None, metavar="M",
                        help="ranges below this are invalid, m (default 0.5)")
    parser.add_argument("--max-range", type=number_arg(0.0, MAX_RANGE_LIMIT_M, above=True), default=None, metavar="M",
                        help="ranges beyond this are invalid, m (default 50 for LMS1xx, 300 for LD-MRS)")
    parser.add_argument("--summary-only", action="store_true", help="print only the summary line")
    parser.add_argument("--strict", action="store_true", help="exit 1 if any telegram could not be decoded")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import itertools
    import json

    from drivers.sick.capture import CaptureError, detect_format, read_capture_chunks
    from drivers.sick.decode_stream import StreamDecoder, detect_protocol

    path = Path(args.file)
    if not path.is_file():
        print(f"atlascar2 decode: {path}: no such file", file=sys.stderr)
        return 2
    from daemon.recording.pcap import capture_kind

    if args.input == "pcap" or (args.input == "auto" and capture_kind(path) is not None):
        return _run_capture(args, path)
    out = sys.stdout
    error: str | None = None
    decoder: StreamDecoder | None = None
    try:
        fmt = detect_format(path) if args.input == "auto" else args.input
        chunks = read_capture_chunks(path, fmt)  # streamed: memory stays bounded whatever the file's size
        head = _head(chunks)
        protocol = args.protocol
        if protocol == "auto":
            protocol = detect_protocol(b"".join(chunk for _, chunk in head)[:_DETECT_BYTES])
            if protocol is None:
                print(f"atlascar2 decode: {path}: no CoLa-A, CoLa-B or LD-MRS start marker found; "
                      "give --protocol and check --input", file=sys.stderr)
                return 2
        options: dict[str, Any] = {}
        if args.min_range is not None:
            options["min_range_m"] = args.min_range
        if args.max_range is not None:
            options["max_range_m"] = args.max_range
        decoder = StreamDecoder(protocol, values=not args.no_values, **options)
        for time_s, chunk in itertools.chain(head, chunks):
            for record in decoder.feed(chunk, time_s):
                if not args.summary_only:
                    out.write(json.dumps(record, separators=(",", ":"), default=json_default) + "\n")
    except (CaptureError, OSError) as exc:
        if decoder is None:
            print(f"atlascar2 decode: {exc}", file=sys.stderr)
            return 2
        error = str(exc)  # the file went bad part way: what came before is printed, then the summary says why
        print(f"atlascar2 decode: {exc}", file=sys.stderr)
    except ValueError as exc:  # range options a decoder refuses (min above max)
        print(f"atlascar2 decode: {exc}", file=sys.stderr)
        return 2
    if error is None:
        for record in decoder.finish():
            if not args.summary_only:
                out.write(json.dumps(record, separators=(",", ":"), default=json_default) + "\n")
    summary = decoder.summary()
    summary["input"] = fmt
    summary["file"] = str(path)
    if error is not None:
        summary["input_error"] = error
    out.write(json.dumps({"summary": summary}, separators=(",", ":")) + "\n")
    if error is not None:
        return 2
    return 1 if args.strict and summary["errors"] else 0


def _run_capture(args: argparse.Namespace, path: Path) -> int:
    import json

    from daemon.commands.common import load_config_or_report
    from daemon.commands.decode_capture import decode_capture
    from daemon.recording.errors import RecordingError
    from daemon.recording.streams import parse_sensor_address, sensors_from_config

    config = load_config_or_report(args.config, "atlascar2 decode") if args.config else None
    if args.config and config is None:
        return 2
    options = {k: v for k, v in (("min_range_m", args.min_range), ("max_range_m", args.max_range)) if v is not None}
    try:
        sensors = [parse_sensor_address(text) for text in args.sensor]
        sensors += sensors_from_config(config) if config is not None else []
        summary, bad = decode_capture(path, args.protocol, sensors, options, not args.no_values, args.summary_only,
                                      json_default)
    except (RecordingError, ValueError) as exc:
        print(f"atlascar2 decode: {exc}", file=sys.stderr)
        return 2
    sys.stdout.write(json.dumps({"summary": summary}, separators=(",", ":")) + "\n")
    if summary["damage"]:
        print(f"atlascar2 decode: {summary['damage']}", file=sys.stderr)
    return 1 if args.strict and bad else 0


_DETECT_BYTES = 1 << 20
"""The protocol is detected from the first markers in at most this much of the start of the stream."""


def _head(chunks: Iterator[tuple[float | None, bytes]]) -> list[tuple[float | None, bytes]]:
    """The first chunks, up to _DETECT_BYTES of them (kept to be decoded after detection)."""
    head, size = [], 0
    for item in chunks:
        head.append(item)
        size += len(item[1])
        if size >= _DETECT_BYTES:
            break
    return head


def json_default(value: Any) -> Any:
    """How a record's numpy arrays, numbers, bytes and tuples are written as JSON."""
    import numpy as np

    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, bytes):
        return value.hex()
    if isinstance(value, tuple):
        return list(value)
    return str(value)
