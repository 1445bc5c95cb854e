"""The pure-Python `DeviceClockMapper` that drivers/sick/timesync.py replaced with compiled kernels, kept as the
reference every estimate of the compiled one must equal bit for bit (tests/sick/test_timesync_kernels.py), and
its hull helpers (`_hull_push`, `_lower_hull`), which tests use to rebuild a window's hull from scratch.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Iterable

from daemon.core.clock import NS_PER_S

log = logging.getLogger(__name__)


class DeviceClockMapper:
    """Offset-and-drift estimate from a device clock (float seconds) to host monotonic nanoseconds.

    Parameters:
        window_samples: at most this many samples are kept (bounded memory).
        window_s: samples older than this much device time behind the newest are dropped.
        min_samples, min_span_s: below either, drift is not estimated (offset only).
        max_drift_ppm: a fitted drift beyond this is clamped (real crystals are within +-100 ppm).
        jump_s: a sample this much earlier than the current estimate says it can be means the device
            clock jumped forward; the estimate restarts from that sample.
    """

    def __init__(self, *, window_samples: int = 512, window_s: float = 60.0, min_samples: int = 8,
                 min_span_s: float = 1.0, max_drift_ppm: float = 500.0, jump_s: float = 0.5) -> None:
        if window_samples < 2:
            raise ValueError(f"window_samples must be at least 2, got {window_samples}")
        if not (window_s > 0 and min_span_s >= 0 and max_drift_ppm >= 0 and jump_s > 0):
            raise ValueError("window_s and jump_s must be > 0, min_span_s and max_drift_ppm >= 0")
        self._window_samples = window_samples
        self._window_s = float(window_s)
        self._min_samples = max(2, min_samples)
        self._min_span_s = float(min_span_s)
        self._max_drift = max_drift_ppm * 1e-6
        self._jump_s = float(jump_s)
        self.resets = 0
        """How many times the estimate restarted (explicitly or on a detected clock jump)."""
        self.last_reset_reason = ""
        """Why the estimate last restarted automatically ("" if it never did)."""
        self._clear()

    # ------------------------------------------------------------------------------------------ public
    def reset(self) -> None:
        """Forget every sample (a device restart or clock change); the next sample starts a new estimate."""
        if self._samples:
            self.resets += 1
        self._clear()

    def _clear(self) -> None:
        # Epoch reference: x = device_s - dev0, y = (host - host0) in s - x; y is the offset in seconds,
        # which keeps the fitted numbers small and well conditioned.
        self._dev0 = 0.0
        self._host0_ns = 0
        self._samples: deque[tuple[float, float]] = deque()
        self._hull: list[tuple[float, float]] = []
        self._sum_x = 0.0
        self._last_dev: float | None = None
        self._fit: tuple[float, float] | None = None  # (intercept a, slope b): y = a + b x

    def observe(self, device_s: float, host_recv_ns: int) -> None:
        """Add one sample: the device time a message carries and the host monotonic time it was received."""
        if not math.isfinite(device_s):
            raise ValueError(f"device time must be finite, got {device_s!r}")
        if self._last_dev is not None:
            if device_s < self._last_dev:
                self._auto_reset(f"device time went backwards ({self._last_dev:.6f} s -> {device_s:.6f} s)")
            else:  # to_host_ns(device_s), written out (samples are there: _last_dev is only set with them)
                fit = self._fit
                if fit is None:
                    fit = self._estimate()
                a, b = fit
                xd = device_s - self._dev0
                early_s = (self._host0_ns + round((xd + a + b * xd) * NS_PER_S) - host_recv_ns) / NS_PER_S
                if early_s > self._jump_s:
                    self._auto_reset(f"device time jumped forward (sample {early_s:.3f} s earlier than possible)")
        samples = self._samples  # (a new deque after a reset above)
        if not samples:
            self._dev0 = device_s
            self._host0_ns = int(host_recv_ns)
        x = device_s - self._dev0
        y = (int(host_recv_ns) - self._host0_ns) / NS_PER_S - x
        sample = (x, y)
        samples.append(sample)
        self._sum_x += x
        _hull_push(self._hull, sample)
        self._last_dev = device_s
        window_s = self._window_s
        while samples and x - samples[0][0] > window_s:
            self._evict()
        while len(samples) > self._window_samples:
            self._evict()
        self._fit = None

    def to_host_ns(self, device_s: float) -> int:
        """The host monotonic time (ns) of a device time. Raises `LookupError` before the first sample."""
        if not self._samples:
            raise LookupError("no device time observed yet: call observe() first")
        fit = self._fit
        a, b = self._estimate() if fit is None else fit
        x = device_s - self._dev0
        return self._host0_ns + round((x + a + b * x) * NS_PER_S)

    @property
    def sample_count(self) -> int:
        """Samples in the window now."""
        return len(self._samples)

    @property
    def has_drift(self) -> bool:
        """True once enough samples span enough time for a drift estimate (before that, drift is 0)."""
        return self._drift_allowed()

    @property
    def drift_ppm(self) -> float:
        """Device clock rate error in parts per million: positive = the device clock runs slow."""
        return self._estimate()[1] * 1e6 if self._samples else 0.0

    @property
    def offset_ns(self) -> int:
        """Host ns minus device ns at the newest sample: `to_host_ns(d) - d * 1e9` there. 0 before any sample."""
        if self._last_dev is None or not self._samples:
            return 0
        return self.to_host_ns(self._last_dev) - round(self._last_dev * NS_PER_S)

    # ----------------------------------------------------------------------------------------- private
    def _auto_reset(self, reason: str) -> None:
        log.warning("device clock estimate reset: %s", reason)
        self.reset()
        self.last_reset_reason = reason

    def _evict(self) -> None:
        old = self._samples.popleft()
        self._sum_x -= old[0]
        hull = self._hull
        if not hull or hull[0] != old:
            return
        # The oldest sample is always a hull vertex. Samples between it and the next vertex may now be on the
        # hull: rebuild only that stretch. It joins hull[1:] convexly, because those samples lay above the
        # evicted edge, so their edges into hull[1] are less steep than it.
        if len(hull) < 2:
            self._hull = _lower_hull(self._samples, math.inf)
            return
        prefix = _lower_hull(self._samples, hull[1][0])
        prefix += hull[2:]
        self._hull = prefix

    def _drift_allowed(self) -> bool:
        samples = self._samples
        return (len(samples) >= self._min_samples and len(self._hull) >= 2
                and samples[-1][0] - samples[0][0] >= self._min_span_s)

    def _estimate(self) -> tuple[float, float]:
        fit = self._fit
        if fit is None:
            hull = self._hull
            samples = self._samples
            slope = 0.0
            # _drift_allowed() and _hull_slope_at(), written out: this runs once for every scan.
            if (len(samples) >= self._min_samples and len(hull) >= 2
                    and samples[-1][0] - samples[0][0] >= self._min_span_s):
                x_mean = self._sum_x / len(samples)
                x1, y1 = hull[0]
                for i in range(1, len(hull)):
                    x2, y2 = hull[i]
                    if x2 >= x_mean:
                        break
                    x1, y1 = x2, y2
                else:
                    (x1, y1), (x2, y2) = hull[-2], hull[-1]
                slope = (y2 - y1) / (x2 - x1)
                slope = min(self._max_drift, max(-self._max_drift, slope))
            # The lowest line of this slope touching the samples; its minimum is attained on a hull vertex.
            intercept = min([y - slope * x for x, y in hull])
            fit = self._fit = (intercept, slope)
        return fit


# The hull helpers are module functions with the arithmetic written out: they run for every sample of every
# scan (and, at an eviction, for the samples up to the next vertex), where a call per point costs more than
# the geometry. Every comparison is the same expression in the same order, so the hull, and with it every
# estimate, does not depend on which of them built it.
def _hull_push(hull: list[tuple[float, float]], p: tuple[float, float]) -> None:
    """Add `p` (x not below the last vertex's) to a lower hull by Andrew's monotone chain."""
    px, py = p
    if hull:
        x2, y2 = hull[-1]
        if px <= x2:
            if py >= y2:
                return
            hull.pop()
    while len(hull) >= 2:
        (x1, y1), (x2, y2) = hull[-2], hull[-1]
        if (x2 - x1) * (py - y1) - (y2 - y1) * (px - x1) > 0:
            break
        hull.pop()
    hull.append(p)


def _lower_hull(samples: Iterable[tuple[float, float]], x_stop: float) -> list[tuple[float, float]]:
    """The lower hull of `samples` (x never decreasing) up to the first with x beyond `x_stop`: `_hull_push`
    of each in turn, with the last two vertices kept in locals (an eviction rebuilds ~10-50 samples every scan,
    and most samples are checked against the last edge once and kept: no list lookup for that check)."""
    hull: list[tuple[float, float]] = []
    push, pop = hull.append, hull.pop
    n = 0
    x1 = y1 = x2 = y2 = 0.0  # the last vertex (x2, y2) while n > 0, the one before it (x1, y1) while n > 1
    for p in samples:
        px, py = p
        if px > x_stop:
            break
        if n and px <= x2:
            if py >= y2:
                continue
            pop()
            n -= 1
            x2, y2 = x1, y1
            if n >= 2:
                x1, y1 = hull[-2]
        while n >= 2:
            if (x2 - x1) * (py - y1) - (y2 - y1) * (px - x1) > 0:
                break
            pop()
            n -= 1
            x2, y2 = x1, y1
            if n >= 2:
                x1, y1 = hull[-2]
        push(p)
        n += 1
        x1, y1 = x2, y2
        x2, y2 = px, py
    return hull
