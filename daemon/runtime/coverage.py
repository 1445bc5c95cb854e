"""What the fresh lidars can vouch for, for planning in degraded mode ("unknown is never free").

Each enabled sensor covers a sector in the vehicle frame: its apex at the mounting, its edges at the
sensor's field of view (`Sensor.effective_field_of_view`), its radius the range up to which a beam without an
echo counts as free (`Sensor.effective_no_echo_free_m`: the rated range on dark targets). Obstacles inside a
sector are handled by the planner as always; what no fresh sector covers is unknown. The car's own footprint
(grown by `fusion.self_margin_m`) counts as covered: the car is there.

When a sensor is stale, the planner is handed the edge of the fresh sensors' coverage as extra obstacle
points, `coverage.boundary_spacing_m` apart (less than the footprint's width), so that in either collision
mode a hypothesis is blocked where its footprint leaves the covered region, exactly as it is blocked by an
obstacle. The coverage depends only on the configuration and on WHICH sensors are fresh, so each set's
points and figures are computed once (shapely, milliseconds) and cached: a degraded cycle pays only for
the extra points in the planner's kernel.

`path_ahead_fraction` is the share of the zone ahead of the bumper (car-wide, `coverage.path_ahead_m` long)
that the set covers; below `coverage.path_ahead_fraction` there is no decision at all.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import shapely

from daemon.core.config.schema import AppConfig, Sensor

_ARC_STEP_RAD = math.radians(0.5)
FOOTPRINT_MARGIN_M = 0.05


@dataclass(frozen=True, eq=False)
class Coverage:
    """The coverage of one set of fresh sensors."""

    sensors: frozenset[str]
    region: shapely.Geometry
    """Union of the sensors' sectors and the car's footprint, vehicle frame."""
    boundary_xy: np.ndarray
    """(K, 2) read-only points on the region's edge within the planner's reach."""
    path_ahead_fraction: float

    def covers(self, x: float, y: float) -> bool:
        return bool(shapely.contains_xy(self.region, x, y))


def sector(sensor: Sensor) -> shapely.Geometry:
    """The sensor's sector in the vehicle frame (2D: yaw only; pitch and roll tilt the plane, not its extent)."""
    m = sensor.mounting
    right, left = sensor.effective_field_of_view
    radius = sensor.effective_no_echo_free_m
    steps = max(2, math.ceil((left - right) / _ARC_STEP_RAD))
    angles = m.yaw + np.linspace(right, left, steps + 1)
    arc = np.column_stack([m.x + radius * np.cos(angles), m.y + radius * np.sin(angles)])
    return shapely.Polygon(np.vstack([[m.x, m.y], arc]))


class CoverageModel:
    """Every enabled sensor's sector, and the coverage of any set of them on demand (cached)."""

    def __init__(self, config: AppConfig) -> None:
        self.config = config
        self.sectors = {name: sector(s) for name, s in config.sensors.items() if s.enabled}
        # The footprint's own area is covered, grown a little so that its edge (a boundary where no sector
        # covers the car's side) never touches the footprint at the start pose: 2.4 cm is the i-MiEV's tail
        # swing at full lock, and the margin stays above it.
        v, margin = config.vehicle, max(config.fusion.self_margin_m, FOOTPRINT_MARGIN_M)
        self.footprint = shapely.box(-v.rear_overhang_m - margin, -v.width_m / 2 - margin,
                                     v.front_overhang_m + margin, v.width_m / 2 + margin)
        ahead = config.coverage.path_ahead_m
        self.path_ahead = shapely.box(v.front_overhang_m, -v.width_m / 2, v.front_overhang_m + ahead, v.width_m / 2)
        # The farthest any planned footprint reaches from the rear axle: longest arc + the footprint's far corner.
        length = config.planner.length
        longest = max((length.max_m, length.fixed_m, *length.per_hypothesis_m))
        self.reach_m = longest + math.hypot(v.front_overhang_m, v.width_m / 2) + 1.0
        self._cache: dict[frozenset[str], Coverage] = {}

    def of(self, sensors: Iterable[str]) -> Coverage:
        key = frozenset(sensors).intersection(self.sectors)
        cached = self._cache.get(key)
        if cached is None:
            cached = self._cache[key] = self._build(key)
        return cached

    def _build(self, names: frozenset[str]) -> Coverage:
        sectors = [self.sectors[n] for n in sorted(names)]
        seen = shapely.union_all(sectors) if sectors else shapely.Polygon()
        region = shapely.union(seen, self.footprint)
        fraction = float(shapely.intersection(seen, self.path_ahead).area / self.path_ahead.area)
        return Coverage(names, region, self._boundary_points(region), fraction)

    def _boundary_points(self, region: shapely.Geometry) -> np.ndarray:
        spacing = self.config.coverage.boundary_spacing_m
        reach = shapely.Point(0.0, 0.0).buffer(self.reach_m, 64)
        edge = shapely.intersection(region.boundary, reach)
        parts = []
        for line in shapely.get_parts(edge):
            if line.length == 0.0:
                continue
            count = max(2, math.ceil(line.length / spacing) + 1)
            parts.append(points_along(shapely.get_coordinates(line), np.linspace(0.0, line.length, count)))
        xy = np.ascontiguousarray(np.vstack(parts)) if parts else np.zeros((0, 2))
        xy.flags.writeable = False
        return xy


def points_along(vertices: np.ndarray, distances: np.ndarray) -> np.ndarray:
    """The points at `distances` (in [0, length]) along the polyline `vertices` (n >= 2, 2).

    GEOS's `line_interpolate_point` with the same arithmetic (the first segment whose running end length
    exceeds the distance, then (p1 - p0) * fraction + p0, its ends exact), vectorised: shapely walks the line
    from its start for every distance, which made the coverage of every sensor set cost 20 ms at start-up.
    """
    delta = np.diff(vertices, axis=0)
    lengths = np.sqrt(delta[:, 0] * delta[:, 0] + delta[:, 1] * delta[:, 1])
    running = np.concatenate(([0.0], np.cumsum(lengths)))
    found = np.searchsorted(running[1:], distances, side="right")
    past_end = found >= lengths.size
    segment = np.minimum(found, lengths.size - 1)
    p0, p1 = vertices[segment], vertices[segment + 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        fraction = (distances - running[segment]) / lengths[segment]
    out = (p1 - p0) * fraction[:, None] + p0
    out[fraction <= 0.0] = p0[fraction <= 0.0]
    out[fraction >= 1.0] = p1[fraction >= 1.0]
    out[past_end] = vertices[-1]
    # GEOS's own rule: distance 0 is the start, even before a segment too short to have a length (its ends
    # 1e-183 apart: the square underflows), which the search above steps over
    out[distances <= 0.0] = vertices[0]
    return out
