"""`ArcPlanner`: the thesis's multi-hypothesis arc planner, one `plan()` call per scan cycle.

Input: a 2D obstacle cloud (N, 2) in the vehicle frame (rear-axle origin, x ahead, y left; from
`planner.fusion`), the vehicle speed, an attractor and optional lane lines. Output: a `PlanResult`.
All hypotheses are built, checked and scored in ONE numba call per cycle (`planner.kernels`); the compiled
code is produced by `warm_up()` at construction, so the first real cycle does not pay for compilation.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from daemon.core.config.schema import Planner, Vehicle
from planner import kernels
from planner.attractor import AttractorPose
from planner.errors import AttractorError, PlannerInputError
from planner.hypotheses import HypothesisSet, speed_length
from planner.records import construct
from planner.result import PlanResult

_KERNELS = {"swept": kernels.evaluate_swept, "thesis": kernels.evaluate_thesis}
_NO_SEGMENTS = np.zeros((0, 4), dtype=np.float64)
SMOOTHING_TOLERANCE_RAD = 1e-9
"""A smoothed mean this close to the chosen angle is the chosen angle: the mean of identical angles can
differ from them in the last bit, which must not cost a collision check or report a smoothing."""


@dataclass(frozen=True, eq=False)
class LaneSegments:
    """Lane or centre lines converted once for the kernels: (M, 4) rows x0, y0, x1, y1, vehicle frame.

    Pass one to `ArcPlanner.plan(lane_lines=...)` when the same lines are used for many cycles (saves the
    conversion, ~10 us, per cycle).
    """

    array: np.ndarray


def lane_segments(lines: Sequence[npt.ArrayLike]) -> LaneSegments:
    """Polylines (each (K, 2), K >= 2) to segments (non-finite segments dropped)."""
    parts = []
    for number, line in enumerate(lines):
        try:
            vertices = np.asarray(line, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise PlannerInputError(f"lane line {number}: not numbers: {exc}") from None
        if vertices.ndim != 2 or vertices.shape[1] != 2 or vertices.shape[0] < 2:
            raise PlannerInputError(f"lane line {number}: expected (K, 2) vertices with K >= 2, "
                                    f"got shape {vertices.shape}")
        segments = np.hstack([vertices[:-1], vertices[1:]])
        parts.append(segments[np.isfinite(segments).all(axis=1)])
    # Writable on purpose (numba types read-only arrays apart, and the kernels are warmed up for writable
    # ones); LaneSegments owns this copy and nothing writes to it.
    return LaneSegments(np.ascontiguousarray(np.vstack(parts)) if parts else _NO_SEGMENTS)


def obstacle_array(points: npt.ArrayLike) -> np.ndarray:
    """Obstacles as the kernels take them: C-contiguous float64 (N, 2) (no copy when they already are).

    Non-finite rows are left in: the kernels ignore them (every comparison with NaN or inf fails the
    reach test), which saves a pass over the cloud.
    A read-only array (a `FusedCloud`'s) is copied: numba compiles read-only arrays as a separate type, and
    the kernels are warmed up for writable ones only (a copy of a few hundred points costs ~1 us, a
    compilation in the scan cycle seconds).
    """
    try:
        array = np.ascontiguousarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise PlannerInputError(f"obstacles: not numbers: {exc}") from None
    if array.ndim != 2 or array.shape[1] != 2:
        if array.size == 0:
            return np.zeros((0, 2), dtype=np.float64)
        raise PlannerInputError(f"obstacles: expected an (N, 2) array of x, y, got shape {array.shape}")
    return array if array.flags.writeable else array.copy()


class ArcPlanner:
    """Plans one cycle at a time; holds the hypothesis set, preallocated buffers and the steering filter.

    `mode` overrides `planner.collision_mode` (`swept`, the default, or `thesis`). Not thread-safe: one
    planner per planning task (the kernels release the GIL, so that task may run in a worker thread).
    """

    def __init__(self, planner: Planner | None = None, vehicle: Vehicle | None = None, *,
                 mode: str | None = None, warm_up: bool = True) -> None:
        self.config = planner or Planner()
        self.vehicle = vehicle or Vehicle()
        self.mode = mode or self.config.collision_mode
        if self.mode not in _KERNELS:
            raise PlannerInputError(f"unknown collision mode {self.mode!r}: expected 'swept' or 'thesis'")
        self._kernel = _KERNELS[self.mode]
        self.hypotheses = HypothesisSet.from_config(self.config.hypotheses, self.config.length, self.vehicle)
        count, nodes = len(self.hypotheses), self.hypotheses.node_count
        self._geometry = np.array([self.vehicle.rear_overhang_m, self.vehicle.front_overhang_m,
                                   self.vehicle.width_m / 2.0])
        weights = self.config.weights
        self._params = np.array([weights.dap, weights.adap, weights.dlo, self.config.dap_norm_m,
                                 self.config.dlo_norm_m, self.config.lane_crossing_factor])
        self._curvature = np.array(self.hypotheses.curvature)  # writable: the type the kernels are warmed for
        # Each plan's lengths, nodes and terms are new arrays the kernel fills and the result then owns (frozen):
        # no copy per cycle, and a result stays valid after later cycles.
        self._nodes_shape = (count, nodes, 3)
        self._terms_shape = (count, kernels.COLUMNS)
        self._attractor = np.empty(3)
        # one-hypothesis buffers for checking the smoothed steering angle
        self._one_curvature = np.empty(1)
        self._one_length = np.empty(1)
        self._one_nodes = np.empty((1, nodes, 3))
        self._one_terms = np.empty((1, kernels.COLUMNS))
        self._history: deque[float] = deque(maxlen=self.config.smoothing_samples)
        self._fixed_goal: AttractorPose | None = None
        if warm_up:
            self.warm_up()

    # ------------------------------------------------------------------------------------------ set-up
    def warm_up(self) -> None:
        """Compile (or load from the disk cache) every kernel call `plan` can make, in both collision modes.

        Runs `plan` itself on the inputs a cycle brings (a read-only cloud as a `FusedCloud`'s, lane lines as
        polylines and as `LaneSegments`) and the smoothing check on a free and on a blocked angle, so every
        kernel sees exactly the dtypes and layouts the real calls pass. The steering history is restored.
        """
        far = np.array([[1e3, 0.0]])
        ahead = np.array([[5.0, 0.0], [5.0, 0.5], [5.0, -0.5]])
        for cloud in (far, ahead):
            cloud.setflags(write=False)  # as planner.fusion hands clouds over
        polylines = [np.array([[0.0, 50.0], [1.0, 50.0]])]
        goal = AttractorPose(10.0, 0.0, 0.0)  # explicit: the configured attractor may need a route
        own_kernel, history = self._kernel, list(self._history)
        try:
            for kernel in _KERNELS.values():
                self._kernel = kernel
                for cloud, lines in ((far, ()), (ahead, polylines), (far, lane_segments(polylines))):
                    self.plan(cloud, 5.0, attractor=goal, lane_lines=lines)
                points = obstacle_array(ahead)
                segments = lane_segments(polylines).array
                for angle in (0.0, 0.1):  # straight into `ahead` (blocked), and a turn
                    self._angle_is_free(angle, 10.0, points, segments, 5.0)
        finally:
            self._kernel = own_kernel
            self._history.clear()
            self._history.extend(history)

    def reset(self) -> None:
        """Forget the steering history (e.g. after a stop, or when planning resumes after stale inputs)."""
        self._history.clear()

    def attractor_from_route(self, previous: tuple[float, float], following: tuple[float, float]) -> AttractorPose:
        return AttractorPose.from_route(previous, following, self.config.attractor.route_lookahead_m)

    # ---------------------------------------------------------------------------------------- planning
    def plan(self, obstacles_xy: npt.ArrayLike, speed_mps: float, *, attractor: AttractorPose | None = None,
             route: tuple[tuple[float, float], tuple[float, float]] | None = None,
             lane_lines: Sequence[npt.ArrayLike] | LaneSegments = ()) -> PlanResult:
        """Plan one cycle.

        `obstacles_xy` (N, 2) vehicle frame, m; `speed_mps` the current speed (its magnitude sizes the
        `speed` length policy); `attractor` overrides everything; else `route` = (previous, next) waypoints
        in the vehicle frame; else the configured fixed attractor. `lane_lines`: polylines (K, 2), or
        `LaneSegments` from `lane_segments()`. Non-finite obstacle rows are ignored.
        """
        points = obstacle_array(obstacles_xy)
        goal = self._resolve_attractor(attractor, route)
        if isinstance(lane_lines, LaneSegments):
            segments = lane_lines.array if lane_lines.array.flags.writeable else lane_lines.array.copy()
        else:
            segments = lane_segments(lane_lines).array if len(lane_lines) else _NO_SEGMENTS
        speed = abs(float(speed_mps)) if math.isfinite(speed_mps) else 0.0
        nominal = self.hypotheses.nominal_length(speed)
        lengths = self.hypotheses.lengths(speed)  # a new array: the result's own
        nodes = np.empty(self._nodes_shape)
        terms = np.empty(self._terms_shape)
        pose = self._attractor
        pose[0] = goal.x  # element writes: a slice assignment converts its tuple first
        pose[1] = goal.y
        pose[2] = goal.heading
        chosen, min_dist = self._kernel(points, self._curvature, lengths, self._geometry, pose, self._params,
                                        segments, nodes, terms)
        clamped = lengths < nominal
        for array in (lengths, clamped, nodes, terms):
            array.setflags(write=False)
        return self._decide(int(chosen), float(min_dist), points, segments, speed, goal, lengths, clamped, nodes,
                            terms)

    def _resolve_attractor(self, attractor: AttractorPose | None,
                           route: tuple[tuple[float, float], tuple[float, float]] | None) -> AttractorPose:
        if attractor is not None:
            return attractor
        if route is not None:
            return self.attractor_from_route(*route)
        if self.config.attractor.mode == "route":
            raise AttractorError("attractor mode 'route' needs the previous and next route waypoints")
        if self._fixed_goal is None:  # made once: the configuration does not change under a planner
            self._fixed_goal = AttractorPose.fixed(self.config.attractor)
        return self._fixed_goal

    def _decide(self, chosen: int, min_dist: float, points: np.ndarray, segments: np.ndarray, speed: float,
                goal: AttractorPose, lengths: np.ndarray, clamped: np.ndarray, nodes: np.ndarray,
                terms: np.ndarray) -> PlanResult:
        angles = self.hypotheses.angles
        reason = None
        smoothed = blocked = False
        if chosen < 0:
            self._history.clear()
            steering: float | None = None
            advised_speed = 0.0
            reason = self._no_free_path_reason(min_dist, terms)
        else:
            steering = float(angles[chosen])
            self._history.append(steering)
            mean = sum(self._history) / len(self._history)
            if len(self._history) > 1 and abs(mean - steering) > SMOOTHING_TOLERANCE_RAD:
                if self._angle_is_free(mean, float(lengths[chosen]), points, segments, speed):
                    steering, smoothed = mean, True
                else:
                    blocked = True
                    self._history.clear()
                    self._history.append(steering)
            advised_speed = self._speed_advice(steering)
        return construct(
            PlanResult, mode=self.mode, speed_mps=speed, attractor=goal, angles=angles,
            curvature=self.hypotheses.curvature, lengths_m=lengths, clamped=clamped, nodes=nodes, terms=terms,
            chosen_index=None if chosen < 0 else chosen, advised_road_wheel_angle=steering, smoothed=smoothed,
            smoothing_blocked=blocked, advised_speed_mps=advised_speed, min_dist_to_obstacles_m=min_dist,
            reason=reason)

    def _one_curvature_of(self, angle: float) -> np.ndarray:
        self._one_curvature[0] = 0.0 if angle == 0.0 else math.tan(angle) / self.vehicle.wheelbase_m
        return self._one_curvature

    def _angle_is_free(self, angle: float, chosen_length: float, points: np.ndarray, segments: np.ndarray,
                       speed: float) -> bool:
        """Collision-check an arbitrary steering angle in this mode (the smoothed mean is not a hypothesis);
        `chosen_length` is the chosen hypothesis's planned length (the per-hypothesis policy's length)."""
        curvature = self._one_curvature_of(angle)
        policy = self.config.length
        nominal = (speed_length(speed, policy) if policy.policy == "speed" else
                   policy.fixed_m if policy.policy == "fixed" else chosen_length)
        limit = math.inf if curvature[0] == 0.0 else math.pi / abs(curvature[0])
        self._one_length[0] = min(nominal, limit)
        self._kernel(points, curvature, self._one_length, self._geometry, self._attractor, self._params, segments,
                     self._one_nodes, self._one_terms)
        return bool(self._one_terms[0, kernels.FS] == 1.0)

    def first_contact_m(self, obstacles_xy: npt.ArrayLike, road_wheel_angle: float, length_m: float) -> float:
        """How far the rear axle travels along the constant-steering arc of `road_wheel_angle` before the exact
        swept footprint first touches an obstacle, m (0: one is inside the footprint now; inf: none within
        `length_m`, which is cut to half a circle). Always the `swept` test, whatever the planning mode: this is
        the driver-assist measure along the arc the car drives now, not a hypothesis."""
        points = obstacle_array(obstacles_xy)
        curvature = self._one_curvature_of(road_wheel_angle)
        limit = math.inf if curvature[0] == 0.0 else math.pi / abs(curvature[0])
        self._one_length[0] = min(max(length_m, 0.0), limit)
        kernels.evaluate_swept(points, curvature, self._one_length, self._geometry, self._attractor, self._params,
                               _NO_SEGMENTS, self._one_nodes, self._one_terms)
        return float(self._one_terms[0, kernels.FIRST_OBSTACLE])

    def _speed_advice(self, steering: float) -> float:
        advice = self.config.speed_advice
        fraction = min(1.0, abs(steering) / self.vehicle.max_road_wheel_angle)
        return advice.straight_mps + (advice.full_lock_mps - advice.straight_mps) * fraction

    def _no_free_path_reason(self, min_dist: float, terms: np.ndarray) -> str:
        first = terms[:, kernels.FIRST_OBSTACLE]
        count = len(self.hypotheses)
        if np.all(first == 0.0):
            where = "an obstacle is inside the footprint at the current pose"
        else:
            longest = int(np.argmax(first))
            where = (f"every arc is blocked, the longest free run is {float(first[longest]):.2f} m "
                     f"at {math.degrees(float(self.hypotheses.angles[longest])):+.1f} deg")
        return (f"no free path: all {count} hypotheses collide ({self.mode} mode): {where}; "
                f"clearance at the current pose {min_dist:.2f} m")
