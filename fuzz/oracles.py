"""What counts as a failure of a fuzz input, and how one run is measured.

- **untyped**: any exception that is not the project's (`Atlascar2Error`): a traceback a user would see;
- **misdecode**: `registry.Misdecode`, raised by a target's own oracle (round trip, frames never sent);
- **slow**: more than `MS_PER_KB` milliseconds per KiB of input (at least one KiB counted), uninstrumented;
- **memory**: a traced allocation peak above `memory_limit(size)`;
- **hang**: no return within `HANG_S` (libFuzzer's -timeout, or the mutation engine's alarm).
A typed error is the expected answer to bad input and counts as a pass.
"""

from __future__ import annotations

import time
import traceback
import tracemalloc
from dataclasses import asdict, dataclass
from pathlib import Path

from daemon.core.errors import Atlascar2Error
from fuzz.registry import Misdecode, Target

MS_PER_KB = 50.0
HANG_S = 10.0
ROOT = Path(__file__).resolve().parents[1]
FAILURE_KINDS = ("untyped", "misdecode", "slow", "memory", "hang", "crash")


def time_limit_s(size: int) -> float:
    """The time an input of `size` bytes may take: MS_PER_KB per KiB, at least one KiB."""
    return MS_PER_KB / 1000.0 * max(1.0, size / 1024.0)


def memory_limit(size: int) -> int:
    """Bytes an input may allocate at its peak: 64 MiB, plus 64 bytes per input byte."""
    return 64 * 1024 * 1024 + 64 * size


@dataclass(frozen=True)
class Outcome:
    kind: str
    """`ok`, `typed`, or one of FAILURE_KINDS."""
    error: str = ""
    """The exception's type and message (shortened)."""
    where: str = ""
    """The innermost project frame it came from, `path:line` (the signature's place)."""
    seconds: float = 0.0
    peak_bytes: int = 0
    absorbed: int = 0
    """Typed errors the target met and handled on the way (a stream goes on after a bad telegram)."""

    @property
    def failed(self) -> bool:
        return self.kind in FAILURE_KINDS

    @property
    def signature(self) -> str:
        """Failures with one signature are one defect (one crasher kept per signature)."""
        return f"{self.kind}:{self.error.split(':', 1)[0]}:{self.where}"

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def _where(exc: BaseException) -> str:
    frames = traceback.extract_tb(exc.__traceback__)
    for frame in reversed(frames):
        path = Path(frame.filename)
        if path.is_relative_to(ROOT) and ".venv" not in path.parts:
            return f"{path.relative_to(ROOT)}:{frame.lineno}"
    return f"{Path(frames[-1].filename).name}:{frames[-1].lineno}" if frames else ""


def classify(exc: BaseException | None) -> Outcome:
    """The outcome of an input that raised `exc` (None: returned normally)."""
    if exc is None:
        return Outcome("ok")
    text = f"{type(exc).__name__}: {exc}"[:300]
    if isinstance(exc, Misdecode):
        return Outcome("misdecode", text, _where(exc))
    if isinstance(exc, Atlascar2Error):
        return Outcome("typed", text)
    return Outcome("untyped", text, _where(exc))


def run_one(target: Target, data: bytes, *, trace_memory: bool = False) -> Outcome:
    """Run `target` once on `data`; the outcome with its duration (and traced peak when asked)."""
    if trace_memory:
        tracemalloc.start()
    start = time.perf_counter()
    absorbed = 0
    try:
        returned = target.run(data)
        absorbed = returned if isinstance(returned, int) else 0
        outcome = classify(None)
    except Exception as exc:  # every exception is an outcome here; BaseException is not ours
        outcome = classify(exc)
    seconds = time.perf_counter() - start
    peak = 0
    if trace_memory:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        if not outcome.failed and peak > memory_limit(len(data)):
            outcome = Outcome("memory", f"MemoryPeak: {peak:,} bytes for {len(data):,} input bytes")
    return Outcome(outcome.kind, outcome.error, outcome.where, seconds, peak, absorbed)


def judge(target: Target, data: bytes, repeats: int = 3) -> Outcome:
    """The outcome of `data` as a regression test sees it, uninstrumented: the first run's exceptions and memory,
    and `slow` when even the fastest of `repeats` runs is over the time limit."""
    outcome = run_one(target, data, trace_memory=True)
    if outcome.failed:
        return outcome
    runs = repeats if outcome.seconds < 10 * time_limit_s(len(data)) else 1  # far over: once is enough
    best = min(run_one(target, data).seconds for _ in range(runs))
    if best > time_limit_s(len(data)):
        return Outcome("slow", f"Slow: {best * 1000:.1f} ms for {len(data):,} bytes ({ms_per_kb(best, len(data)):.1f} "
                               f"ms/KiB; limit {MS_PER_KB:g})", "", best, outcome.peak_bytes)
    return Outcome(outcome.kind, outcome.error, outcome.where, best, outcome.peak_bytes)


def ms_per_kb(seconds: float, size: int) -> float:
    return seconds * 1000.0 / max(1.0, size / 1024.0)
