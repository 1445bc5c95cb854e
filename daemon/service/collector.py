"""Python's cyclic garbage collector, run in the gap after a cycle instead of wherever it falls.

CPython starts a collection when allocations minus deallocations pass a threshold: in the daemon (measured
under bench/e2e.py, Python 3.11) a young one about ten times a second (p50 75 us, up to 8 ms on a loaded
machine), a middle one about once a second (about 1 ms, up to 5 ms), each as likely inside a scan's decode
or a cycle as anywhere. `CycleCollector` moves them:

- `start()`, once start-up is done: everything alive then (modules, numba's dispatchers, the configuration,
  the coverage tables) is frozen out of the collector's view (`gc.freeze()`: no later collection walks it),
  and the automatic threshold is raised to a safety net, so that it stays bounded whatever happens;
- `after_cycle()`, once a cycle's decision and warnings are out: the collection CPython's own thresholds call
  for, now, in the ~20 ms before the next trigger scan;
- `stop()`: the thresholds as they were, the frozen objects back in view (idempotent).
"""

from __future__ import annotations

import gc

SAFETY_THRESHOLD = 50_000
"""Automatic young collections only past this many allocations (about a second of the daemon's, 70 times
CPython's 700): between cycles nothing allocates that much, unless cycles stop being called."""


class CycleCollector:
    def __init__(self) -> None:
        self._saved: tuple[int, int, int] | None = None
        self._young, self._middle, self._old = gc.get_threshold()

    @property
    def active(self) -> bool:
        return self._saved is not None

    def start(self) -> None:
        if self._saved is not None:
            return
        self._saved = gc.get_threshold()
        self._young, self._middle, self._old = self._saved
        gc.collect()
        gc.freeze()
        gc.set_threshold(SAFETY_THRESHOLD, self._middle, self._old)

    def after_cycle(self) -> int | None:
        """Run the generation the counts call for (as CPython would); the generation collected, or None."""
        if self._saved is None:
            return None
        young, middle, old = gc.get_count()
        if old >= self._old:
            generation = 2
        elif middle >= self._middle:
            generation = 1
        elif young >= self._young:
            generation = 0
        else:
            return None
        gc.collect(generation)
        return generation

    def stop(self) -> None:
        if self._saved is None:
            return
        gc.set_threshold(*self._saved)
        gc.unfreeze()
        self._saved = None
