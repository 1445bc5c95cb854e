"""Azimuth bins without atan2: shared by the fusion's reduction and the free-space fans.

Bin k of width w covers azimuths [-pi + offset + k w, -pi + offset + (k + 1) w) (the first bin also takes
[-pi, -pi + offset), the last one ends at pi). A vector's bin is found from its pseudo-angle (a monotonic
stand-in for the azimuth: one division, no branch), a lookup table whose cells are narrower than half a bin
(so each holds at most one bin edge), and one cross product with that edge. That is exact up to rounding,
unlike a polynomial atan2, and free of data-dependent branches: on fresh data every cycle (never the same
twice, as on the car) branchy code lost half its speed to mispredictions (measured).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from daemon.core.jit import njit


def bin_count(bin_rad: float) -> int:
    """Number of azimuth bins of width `bin_rad` covering a full turn (the last one may be narrower)."""
    return math.ceil(2.0 * math.pi / bin_rad - 1e-9)


@njit
def pseudo_angle(x: float, y: float) -> float:  # pragma: no cover - compiled
    """A monotonic image of the azimuth of (x, y) in [0, 4]: -pi -> 0, -pi/2 -> 1, 0 -> 2, pi/2 -> 3, pi -> 4.

    NaN for (0, 0) and for non-finite input (callers skip those).
    """
    d = abs(x) + abs(y)
    if not 0.0 < d < np.inf:  # never taken on real data, so never mispredicted
        return math.nan
    return 2.0 + math.copysign(1.0 - x / d, y)


@njit
def bin_of(x: float, y: float, lut: np.ndarray, step: np.ndarray, cell_edges: np.ndarray,
           cells_per_unit: float) -> int:  # pragma: no cover - compiled
    """The bin of vector (x, y) for the tables of an `AzimuthBins`.

    The kernels repeat these lines inline instead of calling this (or `pseudo_angle`): a call that passes
    arrays costs their reference counts (atomic operations), about 10 times the lookup itself (measured), and
    numba's disk cache does not notice a change to a function a cached kernel calls. Tests check the copies
    against atan2.
    """
    q = pseudo_angle(x, y)
    if not q >= 0.0:
        return 0  # non-finite input: any bin is as good, an index from NaN is not
    j = min(int(q * cells_per_unit), lut.shape[0] - 1)
    # step[j] is 1 where cell j holds the start of the next bin: add it once (x, y) is at or past that edge
    return lut[j] + step[j] * (cell_edges[j, 0] * y - cell_edges[j, 1] * x >= 0.0)


def _azimuth_of_pseudo(q: np.ndarray) -> np.ndarray:
    """Inverse of `pseudo_angle` (vectorised): the azimuth in [-pi, pi] of a pseudo-angle in [0, 4]."""
    unit = np.minimum(np.floor(q), 3.0)
    f = q - unit
    # within each quarter turn the pseudo-angle grows as t / (1 + t) of that quarter's tangent t
    return -math.pi + unit * (math.pi / 2.0) + np.arctan2(f, 1.0 - f)


@dataclass(frozen=True, eq=False)
class AzimuthBins:
    """Tables for one bin width and offset; pass `lut`, `step`, `cell_edges`, `cells_per_unit` to `bin_of`."""

    bin_rad: float
    offset_rad: float
    n_bins: int
    edges: np.ndarray
    """(n_bins + 1, 2) unit vectors of the bin edges (edge k starts bin k; the last is at pi)."""
    lut: np.ndarray
    """Per lookup cell, the bin at the cell's start (int64)."""
    step: np.ndarray
    """Per lookup cell, 1 when the next bin starts inside the cell, else 0 (int64)."""
    cell_edges: np.ndarray
    """Per lookup cell, the unit vector of that next bin's edge (any unit vector when `step` is 0)."""
    cells_per_unit: float

    @classmethod
    def make(cls, bin_rad: float, offset_rad: float = 0.0) -> AzimuthBins:
        if not bin_rad > 0.0:
            raise ValueError(f"bin width must be positive, got {bin_rad}")
        if not 0.0 <= offset_rad < bin_rad:
            raise ValueError(f"bin offset must be in [0, bin width), got {offset_rad}")
        n_bins = bin_count(bin_rad)
        angles = -math.pi + np.minimum(offset_rad + np.arange(n_bins + 1) * bin_rad, 2.0 * math.pi)
        edges = np.ascontiguousarray(np.column_stack([np.cos(angles), np.sin(angles)]))
        # a pseudo-angle unit spans a quarter turn, at most 2 rad per unit: cells of less than w / 2
        cells_per_unit = float(math.ceil(4.0 / bin_rad))
        cells = int(4 * cells_per_unit)
        bounds = _azimuth_of_pseudo(np.arange(cells + 1) / cells_per_unit)

        def bins(azimuth: np.ndarray) -> np.ndarray:
            return np.clip(np.floor((azimuth + math.pi - offset_rad) / bin_rad), 0, n_bins - 1).astype(np.int64)

        start, end = bins(bounds[:-1]), bins(bounds[1:])
        if np.any(end - start > 1):
            raise AssertionError("azimuth lookup cell holds more than one bin edge")
        step = (end > start).astype(np.int64)
        cell_edges = np.ascontiguousarray(edges[np.minimum(start + 1, n_bins)])
        for array in (edges, start, step, cell_edges):
            array.flags.writeable = False
        return cls(bin_rad, offset_rad, n_bins, edges, start, step, cell_edges, cells_per_unit)


@njit
def nearest_per_bin(xy: np.ndarray, n: int, cx: float, cy: float, lut: np.ndarray, step: np.ndarray,
                    cell_edges: np.ndarray, cells_per_unit: float, n_bins: int, best_index: np.ndarray,
                    best_d2: np.ndarray, out_xy: np.ndarray, out_src: np.ndarray,
                    src: np.ndarray) -> int:  # pragma: no cover - compiled
    """Keep the point nearest to (cx, cy) in each azimuth bin; write them in increasing azimuth; return count.

    `best_index` and `best_d2` are scratch arrays of `n_bins` entries; `out_xy` / `out_src` receive the kept
    points and their `src`.
    """
    n_cells = lut.shape[0]
    for k in range(n_bins):
        best_index[k] = -1
        best_d2[k] = np.inf
    for i in range(n):
        dx = xy[i, 0] - cx
        dy = xy[i, 1] - cy
        d2 = dx * dx + dy * dy
        q = pseudo_angle(dx, dy)  # bin_of, inline
        if not q >= 0.0:
            continue  # a non-finite point: never index with NaN
        j = min(int(q * cells_per_unit), n_cells - 1)
        k = lut[j] + step[j] * (cell_edges[j, 0] * dy - cell_edges[j, 1] * dx >= 0.0)
        better = d2 < best_d2[k]
        best_d2[k] = d2 if better else best_d2[k]
        best_index[k] = i if better else best_index[k]
    m = 0
    for k in range(n_bins):
        i = best_index[k]
        if i >= 0:
            out_xy[m, 0] = xy[i, 0]
            out_xy[m, 1] = xy[i, 1]
            out_src[m] = src[i]
            m += 1
    return m
