"""Fuzz targets: a function of bytes, its seeds, and how to run it. Adding a target is a decorator:

    @target("zenoh-decision", seeds=lambda: [encode(example_decision())], dictionary=(b"atlascar2/",))
    def zenoh_decision(data: bytes) -> None:
        \"\"\"Zenoh decision payloads: decode, then re-encode to the same bytes.\"\"\"
        message = decode_decision(data)           # raises the project's typed errors on bad bytes
        expect_round_trip(data, encode(message))  # oracles.Misdecode otherwise

A target raises only the project's typed errors (`Atlascar2Error`) on bad input, or handles them and returns how
many it met (a stream goes on after a bad telegram); any other exception, a `Misdecode`, a hang, an input
slower than the time limit or a memory peak over the limit is a failure.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

Run = Callable[[bytes], object]


@dataclass(frozen=True)
class Target:
    name: str
    run: Run
    seeds: Callable[[], Iterable[bytes]]
    description: str
    numba: bool = False
    """Runs numba kernels on the input: fuzzed with NUMBA_BOUNDSCHECK=1 (an out-of-bounds index is an error)."""
    max_len: int = 16 * 1024
    dictionary: tuple[bytes, ...] = ()
    """Tokens the mutator splices in (start markers, command names, YAML syntax)."""


TARGETS: dict[str, Target] = {}


def target(name: str, *, seeds: Callable[[], Iterable[bytes]], numba: bool = False, max_len: int = 16 * 1024,
           dictionary: Iterable[bytes] = ()) -> Callable[[Run], Run]:
    """Register `fn` as the fuzz target `name` (its docstring's first line describes it)."""

    def register(fn: Run) -> Run:
        if name in TARGETS:
            raise ValueError(f"fuzz target {name!r} registered twice")
        doc = " ".join((fn.__doc__ or name).strip().split("\n\n")[0].split())
        TARGETS[name] = Target(name, fn, seeds, doc, numba, max_len, tuple(dictionary))
        return fn

    return register


class Misdecode(AssertionError):
    """What decoded is not what was sent: a re-encoding that differs, or a frame that was never on the wire."""


def expect(condition: bool, message: str) -> None:
    """Raise Misdecode(message) unless `condition` (an oracle inside a target)."""
    if not condition:
        raise Misdecode(message)


def all_targets() -> dict[str, Target]:
    """Every target, with their modules imported."""
    import fuzz.targets  # noqa: F401  # registers them

    return TARGETS
