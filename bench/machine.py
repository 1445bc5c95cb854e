"""The machine's speed beside a benchmark's absolute figures (machines here differ up to 3x from day to day).

Imported by the bench scripts by module name (a script's own folder is on sys.path): `from machine import
calibration_s`.
"""

from __future__ import annotations

import time

_CALIBRATION = "total = 0\nfor i in range(10_000_000):\n    total += i\n"
"""`.ci/run`'s calibration loop, run as it runs there: at module level (global names), so the figures compare."""


def calibration_s() -> float:
    """The best of three timings of `.ci/run`'s 1e7 pure-Python additions, s (about 0.85 s where the README's
    figures were first measured)."""
    code = compile(_CALIBRATION, "<calibration>", "exec")
    best = float("inf")
    for _ in range(3):
        start = time.perf_counter()
        exec(code, {})
        best = min(best, time.perf_counter() - start)
    return best
