"""The HIL replay's progress bar on stderr (rich): position in the window, elapsed / total, ETA, pass, pause.

    with ReplayProgress(enabled=True) as bar:       # nothing is drawn unless stderr is a terminal
        bar.update(position_s, total_s, loop, paused, speed)

The ETA is the replay time left divided by the speed (the wall time the rest takes), shown as `paused` while
paused and left out when looping (a looping replay ends on q or Ctrl-C).
"""

from __future__ import annotations

from types import TracebackType
from typing import Any


def clock_text(seconds: float) -> str:
    seconds = max(0, int(seconds))
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}" if hours else f"{minutes:02d}:{secs:02d}"


def status_text(position_s: float, total_s: float, loop: int, paused: bool, speed: float, looping: bool) -> str:
    """`00:12 / 01:00  ETA 00:48  x1` (the bar's text; a function of its own so that it is tested)."""
    text = f"{clock_text(position_s)} / {clock_text(total_s)}"
    if paused:
        text += "  paused (space resumes)"
    elif not looping:
        text += f"  ETA {clock_text((total_s - position_s) / speed)}"
    if looping:
        text += f"  pass {loop + 1}"
    return text + f"  x{speed:g}"


class ReplayProgress:
    """A rich progress bar, or nothing (`enabled` False, or stderr not a terminal)."""

    def __init__(self, *, enabled: bool, looping: bool = False) -> None:
        self.looping = looping
        self._progress: Any = None
        self._task: Any = None
        if not enabled:
            return
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TextColumn

        console = Console(stderr=True)
        if not console.is_terminal:
            return
        self._progress = Progress(TextColumn("replay"), BarColumn(), TextColumn("{task.fields[status]}"),
                                  console=console, transient=False)

    @property
    def active(self) -> bool:
        return self._progress is not None

    def __enter__(self) -> ReplayProgress:
        if self._progress is not None:
            self._progress.start()
            self._task = self._progress.add_task("replay", total=1.0, status="waiting for the daemon")
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self._progress is not None:
            self._progress.stop()

    def waiting(self, why: str) -> None:
        if self._progress is not None:
            self._progress.update(self._task, status=why)

    def update(self, position_s: float, total_s: float, loop: int, paused: bool, speed: float) -> None:
        if self._progress is None:
            return
        self._progress.update(self._task, total=max(total_s, 1e-9), completed=min(position_s, total_s),
                              status=status_text(position_s, total_s, loop, paused, speed, self.looping))
