"""Map a sensor's own clock to the host's monotonic clock: offset and drift from the lower envelope.

A sensor stamps each scan with its own clock (LMS1xx: microseconds since start-up; LD-MRS: NTP time of the
sweep). The host sees the bytes later, after a latency that is never negative but varies (device buffering,
TCP, scheduling). So every sample satisfies

    host_recv = offset + (1 + drift) * device_time + latency,   latency >= 0

and the best line through the samples is the one *below* all of them that hugs them most closely: the lower
envelope (the "convex hull" clock-skew estimator of network time measurement). Over a sliding window we keep
the lower convex hull of (device time, host - device time); the fitted line is the hull's supporting line at
the window's mean device time, which is the line below every sample with the smallest total gap to them.

What this cannot know: the constant part of the latency (the smallest latency the link ever shows) is
indistinguishable from the offset, so mapped times are "sweep time + the link's minimum latency". For a
100 Mbit/s LAN this is well under a millisecond.

Use::

    mapper = DeviceClockMapper()
    mapper.observe(scan.start_s, recv_ns)      # once per scan; callers unwrap counters first
    sweep_host_ns = mapper.to_host_ns(scan.start_s)

Accuracy (tests/sick/test_timesync.py): with one sample every 80 ms and 3 ms mean exponential jitter, after
80 s the drift is within 3 ppm and mapped times within 150 us of the truth (plus the latency floor). Each
`observe` is O(1) amortised; memory is bounded by `window_samples`. The window, its hull and the fit live in
arrays updated by one compiled call per sample (`timesync_kernels.observe_sample`, ~3 us per scan with the
mapping against ~13 us in plain Python), with the pure-Python estimator's arithmetic in the same order, so the
estimates are bit-identical to it (tests/sick/test_timesync_kernels.py); the scan decoders' `warm_up()`
compiles it.

Until `min_samples` samples spanning `min_span_s` are in the window, no drift is estimated: the offset is the
smallest host-minus-device difference seen (after one sample, that sample's own offset). Device time going
backwards, or a sample that arrives impossibly early for the current estimate (the device clock jumped
forward: restart, NTP set), resets the estimate.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from daemon.core.clock import NS_PER_S
from drivers.sick import timesync_kernels as kernels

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
        if self._last_dev is not None:
            self.resets += 1
        self._clear()

    def _clear(self) -> None:
        # Epoch reference: x = device_s - dev0, y = (host - host0) in s - x; y is the offset in seconds,
        # which keeps the fitted numbers small and well conditioned. The window and its hull live in arrays
        # that the compiled `observe_sample` updates (drivers/sick/timesync_kernels.py).
        self._dev0 = 0.0
        self._host0_ns = 0
        self._pts, self._ints, self._flts = kernels.new_state(
            self._window_samples, self._min_samples, self._window_s, self._min_span_s, self._max_drift)
        self._last_dev: float | None = None
        self._fit: tuple[float, float] = (0.0, 0.0)  # (intercept a, slope b): y = a + b x, once there are samples

    def observe(self, device_s: float, host_recv_ns: int) -> None:
        """Add one sample: the device time a message carries and the host monotonic time it was received."""
        if not math.isfinite(device_s):
            raise ValueError(f"device time must be finite, got {device_s!r}")
        if self._last_dev is not None:
            if device_s < self._last_dev:
                self._auto_reset(f"device time went backwards ({self._last_dev:.6f} s -> {device_s:.6f} s)")
            else:  # to_host_ns(device_s), written out (samples are there: _last_dev is only set with them)
                a, b = self._fit
                xd = device_s - self._dev0
                early_s = (self._host0_ns + round((xd + a + b * xd) * NS_PER_S) - host_recv_ns) / NS_PER_S
                if early_s > self._jump_s:
                    self._auto_reset(f"device time jumped forward (sample {early_s:.3f} s earlier than possible)")
        if self._last_dev is None:  # the first sample (also after a reset above)
            self._dev0 = float(device_s)  # x is then a float even for an int device time: one kernel signature
            self._host0_ns = int(host_recv_ns)
        x = device_s - self._dev0
        y = (int(host_recv_ns) - self._host0_ns) / NS_PER_S - x
        self._fit = _observe_sample(self._pts, self._ints, self._flts, x, y)
        self._last_dev = device_s

    def to_host_ns(self, device_s: float) -> int:
        """The host monotonic time (ns) of a device time. Raises `LookupError` before the first sample."""
        if self._last_dev is None:
            raise LookupError("no device time observed yet: call observe() first")
        a, b = self._fit
        x = device_s - self._dev0
        return self._host0_ns + round((x + a + b * x) * NS_PER_S)

    @property
    def sample_count(self) -> int:
        """Samples in the window now."""
        return int(self._ints[kernels.COUNT])

    @property
    def has_drift(self) -> bool:
        """True once enough samples span enough time for a drift estimate (before that, drift is 0)."""
        return self._drift_allowed()

    @property
    def drift_ppm(self) -> float:
        """Device clock rate error in parts per million: positive = the device clock runs slow."""
        return self._fit[1] * 1e6 if self._last_dev is not None else 0.0

    @property
    def offset_ns(self) -> int:
        """Host ns minus device ns at the newest sample: `to_host_ns(d) - d * 1e9` there. 0 before any sample."""
        if self._last_dev is None:
            return 0
        return self.to_host_ns(self._last_dev) - round(self._last_dev * NS_PER_S)

    # ----------------------------------------------------------------------------------------- private
    def _auto_reset(self, reason: str) -> None:
        log.warning("device clock estimate reset: %s", reason)
        self.reset()
        self.last_reset_reason = reason

    def _drift_allowed(self) -> bool:
        ints, xs = self._ints, self._pts[0]
        head, count = int(ints[kernels.HEAD]), int(ints[kernels.COUNT])
        newest = xs[(head + count - 1) % len(xs)]
        return (count >= self._min_samples and int(ints[kernels.HULL_LEN]) >= 2
                and float(newest - xs[head]) >= self._min_span_s)

    @property
    def _samples(self) -> list[tuple[float, float]]:
        """The window's samples (x, y), oldest first (a copy, for tests and diagnostics)."""
        pts, ints = self._pts, self._ints
        cap = pts.shape[1]
        index = (int(ints[kernels.HEAD]) + np.arange(int(ints[kernels.COUNT]))) % cap
        return list(zip(pts[0, index].tolist(), pts[1, index].tolist(), strict=True))

    @property
    def _hull(self) -> list[tuple[float, float]]:
        """The window's lower hull (x, y), oldest vertex first (a copy, for tests and diagnostics)."""
        n = int(self._ints[kernels.HULL_LEN])
        return list(zip(self._pts[2, :n].tolist(), self._pts[3, :n].tolist(), strict=True))

    @property
    def _sum_x(self) -> float:
        return float(self._flts[kernels.SUM_X])


_observe_sample = kernels.observe_sample
