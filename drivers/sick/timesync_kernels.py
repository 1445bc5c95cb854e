"""Compiled internals of `drivers.sick.timesync.DeviceClockMapper`: the sample window, its lower hull and the fit.

One `observe_sample` call per scan appends a sample, pushes it onto the hull, evicts what left the window
(rebuilding the hull's first stretch), and returns the fit (intercept, slope). Every comparison and every
sum is the expression the pure-Python estimator used, in the same order (no fastmath, so IEEE arithmetic with
no contraction), so every estimate is bit-identical to it (tests/sick/test_timesync_kernels.py).

State (allocated by `new_state`, owned by one mapper):
    pts: float64 (6, cap): rows 0-1 the samples' x and y as a ring; rows 2-3 the hull's vertices, oldest first;
        rows 4-5 scratch for a rebuilt hull stretch. cap = window_samples + 1 (a sample is appended before
        the window is trimmed back to window_samples).
    ints: int64 (5,): ring head, sample count, hull length, window_samples, min_samples.
    flts: float64 (4,): running sum of x, window_s, min_span_s, max_drift.
"""

from __future__ import annotations

import math

import numpy as np

from daemon.core.jit import njit

HEAD, COUNT, HULL_LEN, WINDOW_SAMPLES, MIN_SAMPLES = range(5)
SUM_X, WINDOW_S, MIN_SPAN_S, MAX_DRIFT = range(4)


def new_state(window_samples: int, min_samples: int, window_s: float, min_span_s: float,
              max_drift: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Empty state arrays for a window of `window_samples` (see the module doc)."""
    pts = np.zeros((6, window_samples + 1))
    ints = np.array([0, 0, 0, window_samples, min_samples], dtype=np.int64)
    flts = np.array([0.0, window_s, min_span_s, max_drift])
    return pts, ints, flts


@njit
def _rebuild(pts: np.ndarray, head: int, count: int, x_stop: float, row: int) -> int:
    """Lower hull of the window's samples (oldest first) up to the first with x beyond `x_stop`, written to
    rows `row`, `row + 1` of `pts`; returns its length. Andrew's monotone chain, as the hull push does it."""
    cap = pts.shape[1]
    n = 0
    for k in range(count):
        j = head + k
        if j >= cap:
            j -= cap
        px = pts[0, j]
        py = pts[1, j]
        if px > x_stop:
            break
        if n > 0 and px <= pts[row, n - 1]:
            if py >= pts[row + 1, n - 1]:
                continue
            n -= 1
        while n >= 2:
            x1 = pts[row, n - 2]
            y1 = pts[row + 1, n - 2]
            x2 = pts[row, n - 1]
            y2 = pts[row + 1, n - 1]
            if (x2 - x1) * (py - y1) - (y2 - y1) * (px - x1) > 0:
                break
            n -= 1
        pts[row, n] = px
        pts[row + 1, n] = py
        n += 1
    return n


@njit
def _evict(pts: np.ndarray, ints: np.ndarray, flts: np.ndarray) -> None:
    """Drop the oldest sample; if it was the hull's first vertex, rebuild the hull up to its second."""
    cap = pts.shape[1]
    head = ints[HEAD]
    ox = pts[0, head]
    oy = pts[1, head]
    head += 1
    if head == cap:
        head = 0
    ints[HEAD] = head
    count = ints[COUNT] - 1
    ints[COUNT] = count
    flts[SUM_X] -= ox
    hn = ints[HULL_LEN]
    if hn == 0 or pts[2, 0] != ox or pts[3, 0] != oy:
        return
    if hn < 2:
        ints[HULL_LEN] = _rebuild(pts, head, count, math.inf, 2)
        return
    # The samples up to the second vertex, rebuilt, replace the first two vertices; the rest is kept (those
    # samples lay above the evicted edge, so their edges into the second vertex are less steep than it).
    k = _rebuild(pts, head, count, pts[2, 1], 4)
    rest = hn - 2
    if k > 2:  # the kept vertices move right: copy from the end
        for i in range(rest - 1, -1, -1):
            pts[2, k + i] = pts[2, 2 + i]
            pts[3, k + i] = pts[3, 2 + i]
    elif k < 2:
        for i in range(rest):
            pts[2, k + i] = pts[2, 2 + i]
            pts[3, k + i] = pts[3, 2 + i]
    for i in range(k):
        pts[2, i] = pts[4, i]
        pts[3, i] = pts[5, i]
    ints[HULL_LEN] = k + rest


@njit
def estimate(pts: np.ndarray, ints: np.ndarray, flts: np.ndarray) -> tuple[float, float]:
    """(intercept, slope): the hull edge over the window's mean x (the last edge beyond the hull's end), its
    slope clamped to +-max_drift, or 0 while too few samples span too little time; the intercept is that of
    the lowest line of this slope touching the samples (attained on a hull vertex). At least one sample."""
    cap = pts.shape[1]
    hn = ints[HULL_LEN]
    count = ints[COUNT]
    head = ints[HEAD]
    last = head + count - 1
    if last >= cap:
        last -= cap
    slope = 0.0
    if count >= ints[MIN_SAMPLES] and hn >= 2 and pts[0, last] - pts[0, head] >= flts[MIN_SPAN_S]:
        x_mean = flts[SUM_X] / count
        i = 1
        while i < hn and pts[2, i] < x_mean:
            i += 1
        if i == hn:
            i = hn - 1
        slope = (pts[3, i] - pts[3, i - 1]) / (pts[2, i] - pts[2, i - 1])
        max_drift = flts[MAX_DRIFT]
        if not slope > -max_drift:  # max(-max_drift, slope), then min(max_drift, ...), as Python picks them
            slope = -max_drift
        if not slope < max_drift:
            slope = max_drift
    intercept = pts[3, 0] - slope * pts[2, 0]
    for i in range(1, hn):
        v = pts[3, i] - slope * pts[2, i]
        if v < intercept:
            intercept = v
    return intercept, slope


@njit
def observe_sample(pts: np.ndarray, ints: np.ndarray, flts: np.ndarray, x: float, y: float) -> tuple[float, float]:
    """Append sample (x, y) (x not below the newest's), trim the window, and return the fit `estimate` gives."""
    cap = pts.shape[1]
    head = ints[HEAD]
    count = ints[COUNT]
    j = head + count
    if j >= cap:
        j -= cap
    pts[0, j] = x
    pts[1, j] = y
    count += 1
    ints[COUNT] = count
    flts[SUM_X] += x
    # push onto the lower hull (Andrew's monotone chain)
    n = ints[HULL_LEN]
    keep = True
    if n > 0 and x <= pts[2, n - 1]:
        if y >= pts[3, n - 1]:
            keep = False
        else:
            n -= 1
    if keep:
        while n >= 2:
            x1 = pts[2, n - 2]
            y1 = pts[3, n - 2]
            x2 = pts[2, n - 1]
            y2 = pts[3, n - 1]
            if (x2 - x1) * (y - y1) - (y2 - y1) * (x - x1) > 0:
                break
            n -= 1
        pts[2, n] = x
        pts[3, n] = y
        n += 1
        ints[HULL_LEN] = n
    window_s = flts[WINDOW_S]
    while ints[COUNT] > 0 and x - pts[0, ints[HEAD]] > window_s:
        _evict(pts, ints, flts)
    while ints[COUNT] > ints[WINDOW_SAMPLES]:
        _evict(pts, ints, flts)
    return estimate(pts, ints, flts)


def warm_up() -> None:
    """Compile (or load from the cache) the kernels for the types the mapper passes, not on the first scan."""
    pts, ints, flts = new_state(4, 2, 1.0, 0.0, 1e-4)
    for i in range(6):
        observe_sample(pts, ints, flts, 0.6 * i, 1e-3 * (i % 2))
