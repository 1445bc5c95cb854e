"""Pause and resume of a HIL replay: an asyncio-friendly control, and the thin terminal layer on top of it.

    control = PlayControl()
    control.pause(); control.resume(); control.toggle()     # from anywhere on the loop (tests, keys, signals)
    await control.wait_playing()                             # returns at once while playing

    with terminal_keys(control, stop):                       # space / p: pause-resume, q: stop
        ...                                                  # nothing at all when stdin is not a terminal

The replay listens to the control (`subscribe`) and holds its timeline while paused: the emulators send
nothing, the CAN player waits, and the daemon's freshness limits then see the silence a stopped car's sensors
would give (its decisions degrade, then stop, with the warnings that say why).
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import sys
from collections.abc import Callable, Iterator
from typing import IO

PAUSE_KEYS = frozenset(b" pP")
STOP_KEYS = frozenset(b"qQ")


class PlayControl:
    """Playing or paused; listeners are called on every change with `paused`."""

    def __init__(self) -> None:
        self._playing = asyncio.Event()
        self._playing.set()
        self._listeners: list[Callable[[bool], None]] = []

    @property
    def paused(self) -> bool:
        return not self._playing.is_set()

    def subscribe(self, listener: Callable[[bool], None]) -> None:
        self._listeners.append(listener)

    def pause(self) -> None:
        if not self.paused:
            self._playing.clear()
            self._changed()

    def resume(self) -> None:
        if self.paused:
            self._playing.set()
            self._changed()

    def toggle(self) -> bool:
        """Pause or resume; True when paused now."""
        if self.paused:
            self.resume()
        else:
            self.pause()
        return self.paused

    async def wait_playing(self) -> None:
        await self._playing.wait()

    def _changed(self) -> None:
        for listener in self._listeners:
            listener(self.paused)


@contextlib.contextmanager
def terminal_keys(control: PlayControl, stop: asyncio.Event, stream: IO[str] | None = None) -> Iterator[bool]:
    """Read single keys from `stream` (stdin) on the running loop while inside: space or p toggles the pause,
    q sets `stop`. The terminal is put in cbreak mode (no echo, no line buffering) and restored on the way
    out. Does nothing (yields False) when the stream is not a terminal: a replay under systemd, in a pipe or
    in a test has no keys."""
    stream = stream if stream is not None else sys.stdin
    try:
        interactive = stream.isatty()
        fd = stream.fileno()
    except (AttributeError, ValueError, OSError):
        interactive = False
    if not interactive:
        yield False
        return
    import termios
    import tty

    saved = termios.tcgetattr(fd)
    loop = asyncio.get_running_loop()

    def on_key() -> None:
        try:
            data = os.read(fd, 32)
        except OSError:
            return
        for key in data:
            if key in PAUSE_KEYS:
                control.toggle()
            elif key in STOP_KEYS:
                stop.set()

    tty.setcbreak(fd)
    loop.add_reader(fd, on_key)
    try:
        yield True
    finally:
        loop.remove_reader(fd)
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)
