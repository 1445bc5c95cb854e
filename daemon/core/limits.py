"""Input limits: how much of a file, a document or a number the project accepts before it refuses (docs/limits.md).

Every input that a person or another program hands us (configuration YAML, scene JSON, captures, CAN logs,
command-line numbers) is bounded here, so that no input can make a command take minutes, gigabytes or a
traceback. Each limit comes with a `LimitError` that says which limit, by how much, and where (key, line or
flag); the callers turn it into their own package's error (`ConfigError`, `SceneError`, `CaptureError`).
"""

from __future__ import annotations

import argparse
import json
import math
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

from daemon.core.errors import Atlascar2Error

MAX_CONFIG_BYTES = 256 * 1024
"""A configuration file; the real car's is about 2 KB."""
MAX_SCENE_BYTES = 8 * 1024 * 1024
"""A scene file for `atlascar2 plan` (a cycle of the real car is under 100 KB of JSON)."""
MAX_SCENE_POINTS = 200_000
"""Obstacle points and lane-line vertices in one scene (a cycle of the real car has under 2,000)."""
MAX_NESTING = 32
"""Nesting of YAML and JSON documents (a configuration is 5 levels deep, a scene 4)."""
MAX_YAML_NODES = 20_000
"""Nodes of a YAML document with every alias expanded (the real configuration has about 200): the limit that
stops an alias bomb before anything is built from it."""
MAX_INT_DIGITS = 20
"""Digits of an integer in a document (no value we read needs more than a 64-bit integer)."""
MAX_JSON_PACKET_BYTES = 4 * 1024 * 1024
"""One packet of a Wireshark JSON export (a 64 KiB TCP payload is 192 KiB of colon hex)."""
MAX_RANGE_LIMIT_M = 1000.0
"""Largest range limit a decoder takes (`decode --min-range/--max-range`); the LD-MRS measures to 655 m."""

_INTEGER = re.compile(r"[-+]?(0b[01_]+|0o?[0-7_]+|0x[0-9a-fA-F_]+|[0-9][0-9_]*|[1-9][0-9_]*(:[0-5]?[0-9])+)")
"""Every form YAML 1.1 (PyYAML's resolver) reads as an integer."""
_JSON_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"', re.DOTALL)


class LimitError(Atlascar2Error, ValueError):
    """An input beyond one of the limits above; the message names the limit and where it was exceeded."""


def check_file_size(path: Path, limit: int, what: str) -> None:
    """Refuse a file larger than `limit` before reading it."""
    size = path.stat().st_size
    if size > limit:
        raise LimitError(f"{what} of {size:,} bytes is larger than the {limit:,} bytes accepted")


def check_finite(value: float, what: str, *, low: float | None = None, high: float | None = None) -> float:
    """`value` when it is a finite number within [low, high]; LimitError naming `what` otherwise."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise LimitError(f"{what}: expected a number, got {value!r}")
    if isinstance(value, int) and abs(value) >= 1 << 63:
        raise LimitError(f"{what}: {str(value)[:24]}... is beyond any value accepted")
    number = float(value)
    if not math.isfinite(number):
        raise LimitError(f"{what}: expected a finite number, got {value!r}")
    if (low is not None and number < low) or (high is not None and number > high):
        bounds = f"[{'-inf' if low is None else low:g}, {'inf' if high is None else high:g}]"
        raise LimitError(f"{what}: {number:g} is outside {bounds}")
    return number


def integer_too_long(text: str) -> bool:
    """True for a YAML or JSON integer literal of more than MAX_INT_DIGITS digits."""
    return len(text) > MAX_INT_DIGITS + 1 and _INTEGER.fullmatch(text) is not None


def json_nesting(data: bytes | str) -> tuple[int, int]:
    """(deepest nesting, line where it is first reached) of a JSON text, without parsing it (linear, numpy)."""
    import numpy as np  # here, not at the top: every command imports this module at start-up

    raw = data.encode("utf-8", "surrogatepass") if isinstance(data, str) else data
    bare = np.frombuffer(_JSON_STRING.sub(lambda m: b"\0" * len(m.group()), raw), dtype=np.uint8)
    steps = np.zeros(len(bare), dtype=np.int32)
    steps[(bare == ord("[")) | (bare == ord("{"))] = 1
    steps[(bare == ord("]")) | (bare == ord("}"))] = -1
    if not len(steps):
        return 0, 1
    depth = np.cumsum(steps)
    deepest = int(depth.max())
    where = int(np.argmax(depth))
    return deepest, raw.count(b"\n", 0, where) + 1


def load_json(text: str | bytes, what: str) -> Any:
    """Parse JSON within the limits: nesting, integer digits, no NaN/Infinity literals. LimitError or
    `json.JSONDecodeError` (a ValueError) on bad input."""
    deepest, line = json_nesting(text)
    if deepest > MAX_NESTING:
        raise LimitError(f"{what}: nested {deepest} levels deep at line {line}; at most {MAX_NESTING} accepted")
    return json.loads(text, parse_int=json_int, parse_constant=json_constant)


def json_int(text: str) -> int:
    """A `parse_int` hook for `json`: refuses integers longer than MAX_INT_DIGITS."""
    if len(text.lstrip("-")) > MAX_INT_DIGITS:
        raise LimitError(f"an integer of {len(text.lstrip('-'))} digits; at most {MAX_INT_DIGITS} accepted")
    return int(text)


def json_constant(text: str) -> float:
    """A `parse_constant` hook for `json`: refuses NaN and Infinity."""
    raise LimitError(f"{text} is not a number JSON allows (and no value here may be infinite or NaN)")


def number_arg(low: float, high: float, *, integer: bool = False, above: bool = False) -> Callable[[str], float]:
    """An argparse `type` for a command-line number: finite, within [low, high] ((low, high] with `above`),
    an integer with `integer`. Anything else is a usage error naming the flag (exit 2), never a traceback."""

    def parse(text: str) -> float:
        try:
            value: float = int(text) if integer else float(text)
        except ValueError:
            kind = "an integer" if integer else "a number"
            raise argparse.ArgumentTypeError(f"expected {kind}, got {text!r}") from None
        if not math.isfinite(value) or value < low or value > high or (above and value == low):
            raise argparse.ArgumentTypeError(f"expected a finite number in {'(' if above else '['}{low:g}, "
                                             f"{high:g}], got {text!r}")
        return value

    parse.__name__ = "integer" if integer else "number"  # what argparse names in its messages
    return parse
