"""One planning cycle: fuse the newest scans, apply the freshness rule, plan on what is fresh.

It knows nothing of sockets, emulators or the wall clock (the caller passes the planning instant), only of
the planner's scan types and the CAN `VehicleState`, so the daemon, the demo and replay run it unchanged.

Freshness rule ("never act on stale data"): every scan older than `freshness.lidar_s` at the planning
instant is left out, and so is the vehicle speed older than `freshness.speed_s` (the CAN driver applies it).

- Every enabled sensor fresh: a full decision, the thesis's planner on the fused cloud.
- Some stale or missing: a DEGRADED decision from the fresh ones, in which what only the missing sensors
  covered is unknown, never free: the edge of the fresh sensors' coverage goes to the planner as obstacle
  points (`daemon.runtime.coverage`), so every hypothesis is blocked where it leaves what was seen.
- No decision at all (a hold, with the input and its age) when the vehicle speed is stale, or when the
  fresh sensors do not cover the path ahead (`coverage.path_ahead_fraction`). Not the previous decision
  (old data). The steering filter is reset on a hold and whenever the set of sensors used changes.

The cycle computes what the decision and the driver-assist checks need: fusion, planning, and one swept
probe along the arc the car drives now. The occupancy grid and the free-space polygon are the dashboard's,
built at its own rate off this path (`daemon.runtime.dashboard`).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Iterable

import numpy as np

from daemon.core.config.schema import AppConfig
from daemon.runtime.coverage import CoverageModel
from daemon.runtime.lanes import first_crossing_m
from daemon.runtime.records import CycleResult, ForwardCheck, Hold
from drivers.obd2.state import Gear, VehicleState
from planner.arc_planner import ArcPlanner, lane_segments
from planner.frames import VehicleMotion
from planner.freespace import FreeSpaceBuilder
from planner.fusion import ScanFuser
from planner.scans import Scan

PROBE_MIN_M = 5.0
PROBE_MAX_M = 60.0
_PRECOMPUTE_SENSORS = 6  # coverage of every subset computed at start for up to this many sensors (2^n sets)


class PlanningCycle:
    """The fuser, the coverage model and the planner, warmed up; `run()` is one cycle. Not thread-safe.

    `timer` measures the cycle's own compute time (`CycleResult.compute_ns`): `time.perf_counter_ns` in the
    daemon; fast replay passes one that always reads 0, since a measured duration is never the same twice
    and its outputs must be (docs/recording.md).
    """

    def __init__(self, config: AppConfig, *, timer: Callable[[], int] = time.perf_counter_ns) -> None:
        self.config = config
        self.timer = timer
        self.fuser = ScanFuser.from_config(config)
        self.planner = ArcPlanner(config.planner, config.vehicle)
        self.coverage = CoverageModel(config)
        self.lanes = lane_segments([np.asarray(line, dtype=float) for line in config.assist.lane_lines])
        self.sensors = config.enabled_sensors
        self._seq = itertools.count(1)
        self._last_used: tuple[str, ...] | None = None
        self.warm_up()

    def warm_up(self) -> None:
        """Compile or load every kernel now (the first real cycle must not pay for JIT), and compute the
        coverage of every set of sensors that can be fresh (so a sensor failing costs no shapely work).

        The fuser's warm-up cloud has the real clouds' array types; it warms the free-space kernels the
        dashboard uses too (the same process compiles them once). The planner warmed itself when made.
        """
        cloud = self.fuser.warm_up()
        FreeSpaceBuilder.from_config(self.config).warm_up(cloud)
        self.planner.first_contact_m(np.array([[5.0, 0.0]]), 0.05, 10.0)
        if len(self.sensors) <= _PRECOMPUTE_SENSORS:
            for size in range(len(self.sensors) + 1):
                for names in itertools.combinations(self.sensors, size):
                    self.coverage.of(names)

    def run(self, scans: Iterable[Scan], vehicle: VehicleState, now_ns: int, trigger: str = "timer") -> CycleResult:
        """One cycle at `now_ns` (host monotonic) from the newest scan per sensor and the vehicle state."""
        started = self.timer()
        speed, road = vehicle.speed, vehicle.road_wheel_angle
        notes: list[str] = []
        motion = signed = None
        if speed.value is not None:
            # CAN speed has no sign: in R the car moves backwards. Without a fresh steering angle the scans
            # (at most freshness.lidar_s old) are moved straight; that error is millimetres at low yaw rates.
            signed = -speed.value if vehicle.gear.value is Gear.R else speed.value
            if road.value is None:
                notes.append(f"no steering angle ({road.reason}): motion compensated as straight")
            motion = VehicleMotion.from_road_wheel_angle(signed, road.value or 0.0, self.config.vehicle.wheelbase_m)
        cloud = self.fuser.fuse(scans, now_ns, motion)
        report = cloud.report
        used = report.used
        left_out = {n: age for n, age, status in zip(report.sensor_names, report.ages_s, report.statuses)
                    if status != "used"}
        coverage = self.coverage.of(used)
        holds = self._holds(speed.value, speed.reason, coverage.path_ahead_fraction, left_out)
        seq = next(self._seq)
        if holds:
            self.planner.reset()
            self._last_used = None
            return CycleResult(seq, now_ns, trigger, vehicle, cloud, used, left_out, tuple(holds), None, None, None,
                               0, self.timer() - started, tuple(notes))
        if used != self._last_used:
            self.planner.reset()  # a decision from other sensors must not be averaged with the previous ones
            self._last_used = used
        # One writable copy of the (read-only) cloud for both kernel calls, which take writable arrays; the
        # forward probe reads its first rows, the cloud alone, in place.
        seen = len(cloud.points_xy)
        points = np.vstack([cloud.points_xy, coverage.boundary_xy]) if left_out else cloud.points_xy.copy()
        assert speed.value is not None
        plan = self.planner.plan(points, speed.value, lane_lines=self.lanes)
        # Forward collision is about driving forwards: in R the obstacles behind matter, which no lidar sees.
        reverse = vehicle.gear.value is Gear.R
        forward = None if reverse else self._forward(points[:seen], road.value or 0.0, speed.value)
        crossing = None
        if self.lanes.array.shape[0]:
            horizon = max(speed.value * self.config.assist.lane_crossing_s, 0.0)
            crossing = first_crossing_m(self.config.vehicle, self.lanes.array, road.value or 0.0, horizon)
        return CycleResult(seq, now_ns, trigger, vehicle, cloud, used, left_out, (), plan, forward, crossing,
                           len(points) - seen, self.timer() - started, tuple(notes))

    def _holds(self, speed: float | None, speed_reason: str | None, ahead: float,
               left_out: dict[str, float | None]) -> list[Hold]:
        holds = []
        if speed is None:
            holds.append(Hold("vehicle_speed", None, f"no fresh vehicle speed ({speed_reason})"))
        if ahead < self.config.coverage.path_ahead_fraction:
            limit = self.config.freshness.lidar_s
            for name, age in left_out.items():
                why = "no scan yet" if age is None else f"newest scan {age:.2f} s old (limit {limit:g} s)"
                holds.append(Hold(name, age, f"{name}: {why}"))
            if not left_out:  # configuration without a sensor that sees ahead
                holds.append(Hold("lidars", None, "no configured lidar covers the path ahead"))
        return holds

    def _forward(self, obstacles: np.ndarray, road_wheel: float, speed: float) -> ForwardCheck:
        assist = self.config.assist
        stopping = speed * assist.reaction_time_s + speed * speed / (2.0 * assist.braking_mps2)
        probe = min(PROBE_MAX_M, max(PROBE_MIN_M, stopping + speed * assist.caution_ttc_s))
        distance = self.planner.first_contact_m(obstacles, road_wheel, probe)
        found = math.isfinite(distance)
        ttc = distance / speed if found and speed > 0.0 else None
        return ForwardCheck(road_wheel, speed, distance if found else None, probe, ttc, stopping)
