"""Draining a stream framer: every complete frame decoded, every bad one reported, the stream kept going.

Clients, emulators and capture readers all run the same loop over a SICK framer (CoLa-A, CoLa-B, LD-MRS):

    for frame, message in decoded_frames(framer, decode, on_error):
        ...                        # each good message, in order, until the framer needs more bytes

`decode(frame)` returns the message, or None to skip the frame (e.g. not a kind this side handles); a
`ProtocolError` from the framer or from `decode` goes to `on_error(exc, frame)`, with `frame` None when
the framing itself failed, and the loop carries on with the next frame: bad input is never fatal.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Protocol, TypeVar

from drivers.sick.errors import ProtocolError

F = TypeVar("F")
F_co = TypeVar("F_co", covariant=True)
M = TypeVar("M")


class Framer(Protocol[F_co]):
    def next_frame(self) -> F_co | None:
        """The next complete frame, None when more bytes are needed; a ProtocolError for a bad one."""
        ...


def decoded_frames(framer: Framer[F], decode: Callable[[F], M | None],
                   on_error: Callable[[ProtocolError, F | None], None]) -> Iterator[tuple[F, M]]:
    """Yield `(frame, decode(frame))` for every frame `framer` holds now; report bad ones to `on_error`."""
    while True:
        try:
            frame = framer.next_frame()
        except ProtocolError as exc:
            on_error(exc, None)
            continue
        if frame is None:
            return
        try:
            message = decode(frame)
        except ProtocolError as exc:
            on_error(exc, frame)
            continue
        if message is not None:
            yield frame, message


def ignore_errors(exc: ProtocolError, frame: object) -> None:
    """An `on_error` for readers that only want the good frames (offline capture loading)."""


def pending_frames(framer: Framer[F]) -> tuple[list[F], list[ProtocolError]]:
    """Every frame `framer` holds now, undecoded, and the framing errors met on the way (tools, fuzzing, tests)."""
    frames: list[F] = []
    errors: list[ProtocolError] = []
    while True:
        try:
            frame = framer.next_frame()
        except ProtocolError as exc:
            errors.append(exc)
            continue
        if frame is None:
            return frames, errors
        frames.append(frame)
