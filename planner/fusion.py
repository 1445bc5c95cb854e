"""Three lidar scans to one 2D obstacle cloud in the vehicle frame, at one planning instant.

Per scan, in this order (each point is counted under the first reason that removes it, see `Reason`):
no echo (range 0 / non-finite, or an LD-MRS point at the origin), the sensor's `min_range_m` / `max_range_m`,
the driver's `valid` mask (its other reasons), then for 3D point scans the configured LD-MRS drop flags and
the height window `[min_height_m, max_height_m]` above the ground, then the car itself (the footprint grown by
`self_margin_m`). Height and self tests are made in the vehicle frame AT THE SCAN'S TIME (the car's body
moves with the sensor); only then is the scan moved to the planning time by the car's constant-curvature
motion over the scan's age. Planar scans (LMS) are not height-filtered: a planar scanner is mounted to see
obstacles at its own height.

Then, optionally, the thesis's azimuth reduction: the point nearest to the reduction centre (default the
vehicle origin, the rear axle, where every planner arc starts) is kept per `Fusion.azimuth_bin` bin, and the
cloud comes out ordered by that azimuth.

Speed: one numba kernel per scan (transform, filters, motion in one pass) writes into arrays allocated for
this cycle, which the returned `FusedCloud` then owns, read-only: a later cycle never changes it.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import numpy as np

from daemon.core.config.schema import AppConfig, Fusion, Sensor, Vehicle
from daemon.core.jit import njit
from planner.azimuth import AzimuthBins, nearest_per_bin
from planner.frames import VehicleMotion, mounting_transform, planar_inverse, pose_change
from planner.records import construct
from planner.scans import FLAG_BITS, PointScan, PolarScan, Scan


class Reason(enum.IntEnum):
    """Why a ray is not an obstacle (0 = it is). Also the index into `SensorReport.removed`."""

    KEPT = 0
    NO_ECHO = 1
    BELOW_MIN_RANGE = 2
    ABOVE_MAX_RANGE = 3
    INVALID = 4
    FLAGGED = 5
    TOO_LOW = 6
    TOO_HIGH = 7
    ON_VEHICLE = 8


_N_REASONS = len(Reason)

# params layout shared by the kernels (one float64 array: fewer arguments, cheaper numba dispatch)
_P_R = 0         # 9: mounting rotation, row-major
_P_T = 9         # 3: mounting translation
_P_PLAN = 12     # 4: c, s, bx, by of scan-time vehicle frame -> planning-time vehicle frame
_P_RANGE = 16    # 2: min, max range
_P_HEIGHT = 18   # 2: min, max height
_P_BOX = 20      # 4: xmin, xmax, ymin, ymax of the grown footprint
_P_LEN = 24


@njit
def _fuse_polar(ranges: np.ndarray, angles: np.ndarray, valid: np.ndarray, params: np.ndarray, sensor_id: int,
                trig: np.ndarray, obs_xy: np.ndarray, obs_src: np.ndarray, ray_xy: np.ndarray, ray_src: np.ndarray,
                ray_reason: np.ndarray, cursor: np.ndarray, counts: np.ndarray) -> None:  # pragma: no cover - compiled
    # trig (3, n): angle, cos, sin of the previous scan's beams; scanners repeat their angles, so the
    # trigonometry is done once per new angle, not once per beam per scan.
    cached = trig.shape[1]
    r00, r01 = params[0], params[1]  # a planar scanner's z is 0: the rotation's third column is not needed
    r10, r11 = params[3], params[4]
    tx, ty = params[9], params[10]
    c, s, bx, by = params[12], params[13], params[14], params[15]
    min_r, max_r = params[16], params[17]
    xmin, xmax, ymin, ymax = params[20], params[21], params[22], params[23]
    n_obs = cursor[0]
    n_ray = cursor[1]
    for i in range(ranges.shape[0]):
        a = angles[i]
        if not math.isfinite(a):
            counts[4] += 1  # a corrupt beam: invalid, and without a direction it is no ray either
            continue
        r = ranges[i]
        reason = 0
        if not (r > 0.0) or r == np.inf:
            reason = 1
            r = max_r  # the ray of a no-echo beam ends at the max range: only its direction means anything
        elif r < min_r:
            reason = 2
        elif r > max_r:
            reason = 3
            r = max_r
        elif not valid[i]:
            reason = 4
        if i < cached and trig[0, i] == a:
            ca = trig[1, i]
            sa = trig[2, i]
        else:
            ca = math.cos(a)
            sa = math.sin(a)
            if i < cached:
                trig[0, i] = a
                trig[1, i] = ca
                trig[2, i] = sa
        # sensor point (r ca, r sa, 0) -> scan-time vehicle frame
        vx = r * (r00 * ca + r01 * sa) + tx
        vy = r * (r10 * ca + r11 * sa) + ty
        if reason == 0 and xmin <= vx <= xmax and ymin <= vy <= ymax:
            reason = 8
        px = c * vx - s * vy + bx
        py = s * vx + c * vy + by
        counts[reason] += 1
        ray_xy[n_ray, 0] = px
        ray_xy[n_ray, 1] = py
        ray_src[n_ray] = sensor_id
        ray_reason[n_ray] = reason
        n_ray += 1
        if reason == 0:
            obs_xy[n_obs, 0] = px
            obs_xy[n_obs, 1] = py
            obs_src[n_obs] = sensor_id
            n_obs += 1
    cursor[0] = n_obs
    cursor[1] = n_ray


# The ray/obstacle bookkeeping at the end of both kernels is written out in each on purpose: an out-of-line
# njit helper returning the two counters cost about 50 us per cycle (measured with bench/planner.py).
@njit
def _fuse_points(xyz: np.ndarray, flags: np.ndarray, valid: np.ndarray, drop_mask: int | np.integer,
                 params: np.ndarray, sensor_id: int, obs_xy: np.ndarray, obs_src: np.ndarray, ray_xy: np.ndarray,
                 ray_src: np.ndarray, ray_reason: np.ndarray, cursor: np.ndarray,
                 counts: np.ndarray) -> None:  # pragma: no cover - compiled
    r00, r01, r02 = params[0], params[1], params[2]
    r10, r11, r12 = params[3], params[4], params[5]
    r20, r21, r22 = params[6], params[7], params[8]
    tx, ty, tz = params[9], params[10], params[11]
    c, s, bx, by = params[12], params[13], params[14], params[15]
    min_r, max_r = params[16], params[17]
    min_z, max_z = params[18], params[19]
    xmin, xmax, ymin, ymax = params[20], params[21], params[22], params[23]
    n_obs = cursor[0]
    n_ray = cursor[1]
    for i in range(xyz.shape[0]):
        x = xyz[i, 0]
        y = xyz[i, 1]
        z = xyz[i, 2]
        r2 = x * x + y * y + z * z
        if not (r2 > 0.0) or r2 == np.inf:
            counts[1] += 1  # no direction either: not a ray at all
            continue
        reason = 0
        if r2 < min_r * min_r:
            reason = 2
        elif r2 > max_r * max_r:
            reason = 3
        elif not valid[i]:
            reason = 4
        elif flags[i] & drop_mask:
            reason = 5
        vx = r00 * x + r01 * y + r02 * z + tx
        vy = r10 * x + r11 * y + r12 * z + ty
        vz = r20 * x + r21 * y + r22 * z + tz
        if reason == 0:
            if vz < min_z:
                reason = 6
            elif vz > max_z:
                reason = 7
            elif xmin <= vx <= xmax and ymin <= vy <= ymax:
                reason = 8
        px = c * vx - s * vy + bx
        py = s * vx + c * vy + by
        counts[reason] += 1
        ray_xy[n_ray, 0] = px
        ray_xy[n_ray, 1] = py
        ray_src[n_ray] = sensor_id
        ray_reason[n_ray] = reason
        n_ray += 1
        if reason == 0:
            obs_xy[n_obs, 0] = px
            obs_xy[n_obs, 1] = py
            obs_src[n_obs] = sensor_id
            n_obs += 1
    cursor[0] = n_obs
    cursor[1] = n_ray


# ------------------------------------------------------------------------------------------------ reports
SensorStatus = Literal["used", "stale", "missing"]
_NO_COUNTS = (0,) * _N_REASONS


@dataclass(frozen=True)
class SensorReport:
    """What became of one configured sensor's scan this cycle.

    `removed[reason]` counts the points under each `Reason` (index 0 = kept); `remaining()` gives the count
    left after each filter. `age_s` is planning time minus the scan's stamp (None when no scan came). A stale
    or missing sensor contributes nothing.
    """

    sensor: str
    status: SensorStatus
    age_s: float | None = None
    received: int = 0
    removed: tuple[int, ...] = _NO_COUNTS

    @property
    def kept(self) -> int:
        return self.removed[Reason.KEPT]

    def remaining(self) -> dict[str, int]:
        """Points left after each filter, in the order the filters are applied."""
        left = self.received
        result = {"received": left}
        for reason in list(Reason)[1:]:
            left -= self.removed[reason]
            result[reason.name.lower()] = left
        return result

    def as_dict(self) -> dict[str, object]:
        return {"sensor": self.sensor, "status": self.status, "age_s": self.age_s, "received": self.received,
                "removed": {reason.name.lower(): self.removed[reason] for reason in list(Reason)[1:]},
                "kept": self.kept}


@dataclass(frozen=True, eq=False)
class FusionReport:
    """Per-sensor outcome of one fusion, the motion used, and the reduction's effect.

    The per-sensor `SensorReport`s are built on first access (`sensors`), not in the scan cycle.
    """

    plan_ns: int
    sensor_names: tuple[str, ...]
    statuses: tuple[SensorStatus, ...]
    ages_s: tuple[float | None, ...]
    received: tuple[int, ...]
    counts: np.ndarray  # (S, len(Reason)) int64, read-only
    motion: VehicleMotion | None
    points_before_reduction: int
    points_after_reduction: int
    unknown_sensors: tuple[str, ...] = ()

    @cached_property
    def sensors(self) -> tuple[SensorReport, ...]:
        return tuple(SensorReport(name, status, age, received,
                                  tuple(int(v) for v in row) if status == "used" else _NO_COUNTS)
                     for name, status, age, received, row in zip(self.sensor_names, self.statuses, self.ages_s,
                                                                 self.received, self.counts))

    def sensor(self, name: str) -> SensorReport:
        return self.sensors[self.sensor_names.index(name)]

    @property
    def used(self) -> tuple[str, ...]:
        return tuple(n for n, s in zip(self.sensor_names, self.statuses) if s == "used")

    @property
    def stale(self) -> tuple[str, ...]:
        return tuple(n for n, s in zip(self.sensor_names, self.statuses) if s == "stale")

    @property
    def missing(self) -> tuple[str, ...]:
        return tuple(n for n, s in zip(self.sensor_names, self.statuses) if s == "missing")

    @property
    def all_used(self) -> bool:
        return all(status == "used" for status in self.statuses)

    def as_dict(self) -> dict[str, object]:
        return {"plan_ns": self.plan_ns, "sensors": [report.as_dict() for report in self.sensors],
                "motion": None if self.motion is None else {"speed_mps": self.motion.speed_mps,
                                                            "yaw_rate_rps": self.motion.yaw_rate_rps},
                "points_before_reduction": self.points_before_reduction,
                "points_after_reduction": self.points_after_reduction,
                "unknown_sensors": list(self.unknown_sensors)}


@dataclass(frozen=True, eq=False)
class FusedCloud:
    """The obstacle cloud at one planning instant, vehicle frame, plus every ray for the free-space stage.

    Every array is read-only and belongs to this cloud alone (a later cycle never changes it).

    - `points_xy` (N, 2) float64, C-contiguous: the obstacles for the planner. With the azimuth reduction on,
      the nearest point per bin about `reduction_centre_xy`, ordered by that azimuth from -pi; otherwise all
      of them in scan order. `points_sensor[i]` (int8) indexes `sensors`.
    - `all_points_xy` / `all_points_sensor`: the obstacles before the reduction (the same arrays when it is off).
    - `ray_end_xy` (R, 2), `ray_sensor` (int8), `ray_reason` (uint8 `Reason`): every ray of every used scan, in
      scan order. The end is the measured point, or for a no-echo LMS beam the point at the sensor's max
      range (only its direction means anything). LD-MRS points without a range have no direction and are no
      rays. `ray_reason == 0` (`Reason.KEPT`) is an obstacle: an echo that passed every filter.
    - `origins_xy` (S, 2), `headings_rad` (S,): each sensor's position and heading at the planning time (the
      rays' origins); NaN for a sensor whose scan was not used.
    """

    plan_ns: int
    sensors: tuple[str, ...]
    points_xy: np.ndarray
    points_sensor: np.ndarray
    all_points_xy: np.ndarray
    all_points_sensor: np.ndarray
    ray_end_xy: np.ndarray
    ray_sensor: np.ndarray
    ray_reason: np.ndarray
    origins_xy: np.ndarray
    headings_rad: np.ndarray
    reduction_centre_xy: tuple[float, float]
    report: FusionReport

    def __len__(self) -> int:
        return int(self.points_xy.shape[0])

    @property
    def ray_is_obstacle(self) -> np.ndarray:
        return self.ray_reason == Reason.KEPT


# ------------------------------------------------------------------------------------------------- fuser
def _read_only(*arrays: np.ndarray) -> None:
    for array in arrays:
        array.setflags(write=False)


class ScanFuser:
    """Fuses the scans of the configured, enabled sensors; one instance per daemon, reused every cycle.

    Precomputes each mounting's rotation; per cycle it only adds the motion since each scan. Not thread-safe
    (it keeps small scratch arrays); the `FusedCloud` it returns is independent of it.
    """

    def __init__(self, sensors: Mapping[str, Sensor], fusion: Fusion, vehicle: Vehicle, lidar_freshness_s: float,
                 reduction_centre_xy: tuple[float, float] = (0.0, 0.0)) -> None:
        enabled = [(name, sensor) for name, sensor in sensors.items() if sensor.enabled]
        if len(enabled) > 127:
            raise ValueError("at most 127 sensors (the sensor index is an int8)")
        self.sensors = tuple(name for name, _ in enabled)
        self._index = {name: i for i, name in enumerate(self.sensors)}
        self.fusion = fusion
        self.lidar_freshness_s = lidar_freshness_s
        self._freshness_ns = round(lidar_freshness_s * 1e9)
        self.reduction_centre_xy = (float(reduction_centre_xy[0]), float(reduction_centre_xy[1]))
        self._drop_mask = np.uint8(sum(FLAG_BITS[name] for name in set(fusion.ldmrs_drop_flags)))
        margin = fusion.self_margin_m
        self.footprint_box = (-vehicle.rear_overhang_m - margin, vehicle.front_overhang_m + margin,
                              -vehicle.width_m / 2 - margin, vehicle.width_m / 2 + margin)
        """(xmin, xmax, ymin, ymax): points inside are the car itself."""
        self._params = np.zeros((len(enabled), _P_LEN))
        self._mount_xy: list[tuple[float, float, float, float]] = []  # tx, ty, and the sensor x axis (rx, ry)
        for i, (_, sensor) in enumerate(enabled):
            rotation, translation = mounting_transform(sensor.mounting)
            p = self._params[i]
            p[_P_R:_P_R + 9] = rotation.ravel()
            p[_P_T:_P_T + 3] = translation
            p[_P_RANGE:_P_RANGE + 2] = sensor.min_range_m, sensor.max_range_m
            p[_P_HEIGHT:_P_HEIGHT + 2] = fusion.min_height_m, fusion.max_height_m
            p[_P_BOX:_P_BOX + 4] = self.footprint_box
            self._mount_xy.append((float(translation[0]), float(translation[1]),
                                   float(rotation[0, 0]), float(rotation[1, 0])))
        self._trig = [np.full((3, 1081), np.nan) for _ in enabled]
        self._cursor = np.zeros(2, dtype=np.int64)
        self._bins = AzimuthBins.make(fusion.azimuth_bin) if fusion.azimuth_bin > 0 else None
        self._n_bins = self._bins.n_bins if self._bins is not None else 0
        self._bin_index = np.empty(max(1, self._n_bins), dtype=np.int64)
        self._bin_d2 = np.empty(max(1, self._n_bins))

    @classmethod
    def from_config(cls, config: AppConfig, reduction_centre_xy: tuple[float, float] = (0.0, 0.0)) -> ScanFuser:
        return cls(config.sensors, config.fusion, config.vehicle, config.freshness.lidar_s, reduction_centre_xy)

    def warm_up(self) -> FusedCloud:
        """Compile (or load from the cache) every kernel, so the first real cycle pays no JIT.

        Returns a cloud of the real types (read-only arrays), for warming up what consumes clouds: numba
        compiles a separate version of a kernel for read-only arrays, so warm it with these, not np.zeros.
        """
        polar = [PolarScan(name, np.full(3, 5.0), np.array([-0.1, 0.0, 0.1]), np.ones(3, bool), 0)
                 for name in self.sensors]
        points = [PointScan(name, np.array([[5.0, 0.0, 0.5]]), np.zeros(1, np.uint8), np.ones(1, bool), 0)
                  for name in self.sensors]
        self.fuse(points, 0, None)
        cloud = self.fuse(polar, 0, VehicleMotion(1.0, 0.1))
        for trig in self._trig:  # the warm-up angles must not linger in the cache
            trig.fill(np.nan)
        return cloud

    def fuse(self, scans: Iterable[Scan] | Mapping[str, Scan], plan_ns: int,
             motion: VehicleMotion | None) -> FusedCloud:
        """One cloud at `plan_ns` (host monotonic ns) from the newest scan of each configured sensor.

        `motion` is the car's speed and yaw rate at planning time; None = unknown: the scans are used where
        they were measured (the report's `motion` is None). Scans of sensors not in the configuration are
        ignored and named in the report.
        """
        if not isinstance(scans, list) and isinstance(scans, Mapping):  # the cycle's list skips the ABC check
            scans = scans.values()
        n_sensors = len(self.sensors)
        newest: list[Scan | None] = [None] * n_sensors
        unknown: tuple[str, ...] = ()
        for scan in scans:
            i = self._index.get(scan.sensor)
            if i is None:
                unknown += (scan.sensor,)
                continue
            old = newest[i]
            if old is None or scan.stamp_ns > old.stamp_ns:
                newest[i] = scan
        sizes = [0] * n_sensors
        capacity = 1
        for i, scan in enumerate(newest):
            if scan is not None:
                sizes[i] = size = len(scan)
                capacity += size
        obs_xy = np.empty((capacity, 2))
        obs_src = np.empty(capacity, dtype=np.int8)
        ray_xy = np.empty((capacity, 2))
        ray_src = np.empty(capacity, dtype=np.int8)
        ray_reason = np.empty(capacity, dtype=np.uint8)
        counts = np.zeros((n_sensors, _N_REASONS), dtype=np.int64)
        origins = np.empty((n_sensors, 2))  # np.full's Python wrapper costs more than these fills
        origins.fill(np.nan)
        headings = np.empty(n_sensors)
        headings.fill(np.nan)
        cursor = self._cursor
        cursor[0] = cursor[1] = 0
        statuses: list[SensorStatus] = []
        ages: list[float | None] = []
        received: list[int] = []
        for i, scan in enumerate(newest):
            if scan is None:
                statuses.append("missing")
                ages.append(None)
                received.append(0)
                continue
            age_ns = plan_ns - scan.stamp_ns
            ages.append(age_ns * 1e-9)
            received.append(sizes[i])
            if abs(age_ns) > self._freshness_ns:
                statuses.append("stale")
                continue
            statuses.append("used")
            params = self._params[i]
            if motion is None:
                c, s, bx, by = 1.0, 0.0, 0.0, 0.0
            else:
                c, s, bx, by = planar_inverse(*pose_change(motion, age_ns * 1e-9))
            params[_P_PLAN] = c  # element writes: a slice assignment from a tuple converts it first
            params[_P_PLAN + 1] = s
            params[_P_PLAN + 2] = bx
            params[_P_PLAN + 3] = by
            tx, ty, rx, ry = self._mount_xy[i]
            origins[i, 0] = c * tx - s * ty + bx
            origins[i, 1] = s * tx + c * ty + by
            headings[i] = math.atan2(s * rx + c * ry, c * rx - s * ry)
            if isinstance(scan, PolarScan):
                trig = self._trig[i]
                if trig.shape[1] < sizes[i]:
                    trig = self._trig[i] = np.full((3, sizes[i]), np.nan)
                _fuse_polar(scan.ranges_m, scan.angles_rad, scan.valid, params, i, trig, obs_xy, obs_src,
                            ray_xy, ray_src, ray_reason, cursor, counts[i])
            else:
                _fuse_points(scan.xyz_m, scan.flags, scan.valid, self._drop_mask, params, i, obs_xy, obs_src,
                             ray_xy, ray_src, ray_reason, cursor, counts[i])

        n_obs = int(cursor[0])
        n_ray = int(cursor[1])
        if self._bins is not None and n_obs:
            size = min(n_obs, self._n_bins)
            points_xy = np.empty((size, 2))
            points_src = np.empty(size, dtype=np.int8)
            bins = self._bins
            kept = nearest_per_bin(obs_xy, n_obs, self.reduction_centre_xy[0], self.reduction_centre_xy[1],
                                   bins.lut, bins.step, bins.cell_edges, bins.cells_per_unit, self._n_bins,
                                   self._bin_index, self._bin_d2, points_xy, points_src, obs_src)
            _read_only(points_xy, points_src)
            points_xy = points_xy[:kept]
            points_src = points_src[:kept]
            reduced = True
        else:
            reduced = False
        # read-only first, then slice: the views inherit it (one flag write per buffer, not per view)
        _read_only(obs_xy, obs_src, ray_xy, ray_src, ray_reason, origins, headings, counts)
        all_xy = obs_xy[:n_obs]
        all_src = obs_src[:n_obs]
        if not reduced:
            points_xy, points_src = all_xy, all_src
        report = construct(FusionReport, plan_ns=plan_ns, sensor_names=self.sensors, statuses=tuple(statuses),
                            ages_s=tuple(ages), received=tuple(received), counts=counts, motion=motion,
                            points_before_reduction=n_obs, points_after_reduction=int(points_xy.shape[0]),
                            unknown_sensors=unknown)
        return construct(FusedCloud, plan_ns=plan_ns, sensors=self.sensors, points_xy=points_xy,
                          points_sensor=points_src, all_points_xy=all_xy, all_points_sensor=all_src,
                          ray_end_xy=ray_xy[:n_ray], ray_sensor=ray_src[:n_ray], ray_reason=ray_reason[:n_ray],
                          origins_xy=origins, headings_rad=headings, reduction_centre_xy=self.reduction_centre_xy,
                          report=report)
