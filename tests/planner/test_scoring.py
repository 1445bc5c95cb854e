"""Planner behaviour: the thesis's score terms on hand-computed cases, choices, smoothing, attractor, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from daemon.core.config.schema import Hypotheses, Length, Planner, Vehicle, Weights
from planner import kernels
from planner.arc_planner import ArcPlanner, PlannerInputError
from planner.attractor import AttractorError, AttractorPose
from planner.hypotheses import arc_pose

VEHICLE = Vehicle()
REAR, FRONT, HW = VEHICLE.rear_overhang_m, VEHICLE.front_overhang_m, VEHICLE.width_m / 2
NONE = np.zeros((0, 2))


def corners(x: float, y: float, heading: float) -> list[tuple[float, float]]:
    c, s = math.cos(heading), math.sin(heading)
    return [(x + c * u - s * v, y + s * u + c * v) for u, v in ((-REAR, -HW), (FRONT, -HW), (FRONT, HW), (-REAR, HW))]


def one(angle_deg: float, length_m: float, nodes: int, **planner: object) -> ArcPlanner:
    config = Planner(hypotheses=Hypotheses(steering_angles_deg=(angle_deg,), nodes=nodes),
                     length=Length(policy="fixed", fixed_m=length_m), **planner)
    return ArcPlanner(config, VEHICLE)


@pytest.mark.parametrize("angle_deg", [0.0, 10.0])
def test_score_terms_by_hand(angle_deg: float) -> None:
    weights = Weights(dap=0.2, adap=0.3, dlo=0.5)
    planner = one(angle_deg, 5.0, 5, weights=weights)
    goal = AttractorPose(3.2, 0.5, 0.1)
    obstacle = (10.0, 3.0)
    result = planner.plan(np.array([obstacle]), 2.0, attractor=goal)
    k = math.tan(math.radians(angle_deg)) / VEHICLE.wheelbase_m
    poses = [arc_pose(k, 5.0 * i / 5) for i in range(1, 6)]
    distances = [math.hypot(x - goal.x, y - goal.y) for x, y, _ in poses]
    nearest = int(np.argmin(distances))
    dap = distances[nearest]
    adap = abs(poses[nearest][2] - goal.heading)
    tested = [(0.0, 0.0, 0.0), *poses[:nearest + 1]]
    dlo = min(10.0, min(math.hypot(cx - obstacle[0], cy - obstacle[1]) for pose in tested for cx, cy in corners(*pose)))
    row = result.hypothesis(0)
    assert row.nearest_node == nearest and row.tested_poses == nearest + 2
    assert row.dap_m == pytest.approx(dap) and row.adap_rad == pytest.approx(adap)
    assert row.dlo_m == pytest.approx(dlo)
    assert row.dap_norm == pytest.approx(1 - dap / 8) and row.adap_norm == pytest.approx(1 - adap / math.pi)
    assert row.dlo_norm == pytest.approx(dlo / 10)
    assert row.fs == 1.0 and row.cl == 1.0
    assert row.score == pytest.approx(0.2 * (1 - dap / 8) + 0.3 * (1 - adap / math.pi) + 0.5 * dlo / 10)
    # the thesis metric: corners of the current pose only, capped at 10 m
    start = min(math.hypot(cx - obstacle[0], cy - obstacle[1]) for cx, cy in corners(0, 0, 0))
    assert result.min_dist_to_obstacles_m == pytest.approx(start)


def test_norms_saturate_and_adap_wraps() -> None:
    planner = one(0.0, 4.0, 4)
    result = planner.plan(np.array([[60.0, 0.0]]), 2.0, attractor=AttractorPose(30.0, 0.0, math.radians(350)))
    row = result.hypothesis(0)
    assert row.dap_m == pytest.approx(26.0) and row.dap_norm == 0.0        # max(0, 1 - 26/8)
    assert row.adap_rad == pytest.approx(math.radians(10))                  # 350 deg wraps to 10 deg
    assert row.dlo_m == 10.0 and row.dlo_norm == 1.0                        # DLO starts at 10 m
    assert result.min_dist_to_obstacles_m == 10.0


def test_left_turn_lane_factor_and_ties_go_to_the_first() -> None:
    config = Planner(hypotheses=Hypotheses(steering_angles_deg=(5.0, -5.0, 5.0)),
                     length=Length(policy="fixed", fixed_m=6.0))
    planner = ArcPlanner(config, VEHICLE)
    result = planner.plan(NONE, 3.0, attractor=AttractorPose(6.0, 0.0))
    assert result.scores[0] == result.scores[1] == result.scores[2]  # mirror images score alike
    assert result.chosen_index == 0
    lane = [np.array([[2.0, -5.0], [2.0, 5.0]])]
    result = planner.plan(NONE, 3.0, attractor=AttractorPose(6.0, 0.0), lane_lines=lane)
    assert list(result.terms[:, kernels.CL]) == [0.4, 1.0, 0.4]
    assert result.chosen_index == 1 and result.scores[0] == pytest.approx(0.4 * result.scores[1])


@pytest.mark.parametrize("mode", ["swept", "thesis"])
def test_chosen_hypothesis_avoids_a_wall_ahead(mode: str) -> None:
    wall = np.column_stack([np.full(61, 8.0), np.linspace(-3.5, 0.0, 61)])  # right half closed up to the centre
    x = np.linspace(-1, 25, 105)
    right = np.column_stack([x, np.full(x.size, -3.6)])
    left = np.column_stack([x, np.full(x.size, 3.6)])[(x < 9) | (x > 16)]  # a side road opens on the left
    obstacles = np.vstack([wall, right, left])
    planner = ArcPlanner(Planner(collision_mode=mode, length=Length(policy="fixed", fixed_m=10.0)), VEHICLE)
    result = planner.plan(obstacles, 8.0)
    assert result.fs[0] == 0.0  # straight runs into the wall
    chosen = result.chosen
    assert chosen is not None and chosen.fs == 1.0 and chosen.road_wheel_angle > 0.0
    assert result.advised_speed_mps == pytest.approx(10 + (1 - 10) * abs(chosen.road_wheel_angle) / math.radians(41.5))
    # independent check of the swept mode's verdict: no wall point inside footprints sampled every 1 cm
    from test_geometry import sampled_union_distance
    if mode == "swept":
        assert sampled_union_distance(obstacles, chosen.curvature, chosen.length_m).min() > 0.0
        assert result.first_obstacle_m[0] == pytest.approx(8.0 - FRONT)


def test_all_blocked_reports_no_free_path() -> None:
    ring = 4.0 * np.column_stack([np.cos(np.linspace(0, 2 * math.pi, 720)), np.sin(np.linspace(0, 2 * math.pi, 720))])
    planner = ArcPlanner(Planner(), VEHICLE)
    result = planner.plan(ring + np.array([1.4, 0.0]), 6.0)
    assert result.chosen_index is None and not result.free
    assert result.advised_speed_mps == 0.0 and result.advised_road_wheel_angle is None
    assert result.reason.startswith("no free path: all 27 hypotheses collide")
    assert np.all(result.fs == 0.0) and np.all(result.scores == 0.0)
    assert np.all(np.isfinite(result.first_obstacle_m))
    assert result.to_dict()["reason"] == result.reason


def test_point_between_nodes_is_missed_by_thesis_mode_and_caught_by_swept() -> None:
    config = Planner(hypotheses=Hypotheses(steering_angles_deg=(0.0,), nodes=10),
                     length=Length(policy="fixed", fixed_m=40.0), attractor={"x_m": 100.0})
    # nodes every 4 m: the footprint at node 3 ends at 12 + 3.17, the one at node 4 starts at 16 - 0.425
    gap_point = np.array([[12.0 + FRONT + 0.2, 0.0]])
    thesis = ArcPlanner(config, VEHICLE, mode="thesis").plan(gap_point, 5.0)
    swept = ArcPlanner(config, VEHICLE, mode="swept").plan(gap_point, 5.0)
    assert thesis.fs[0] == 1.0 and thesis.free
    assert swept.fs[0] == 0.0 and not swept.free
    assert swept.first_obstacle_m[0] == pytest.approx(12.2)


def test_thesis_mode_tests_only_up_to_the_node_nearest_the_attractor() -> None:
    config = Planner(hypotheses=Hypotheses(steering_angles_deg=(0.0,), nodes=10),
                     length=Length(policy="fixed", fixed_m=10.0), attractor={"x_m": 3.0})
    beyond = np.array([[9.0, 0.0]])  # on the path, past node 3 (3 m) + front overhang
    assert ArcPlanner(config, VEHICLE, mode="thesis").plan(beyond, 5.0).free
    assert not ArcPlanner(config, VEHICLE, mode="swept").plan(beyond, 5.0).free


def smoothing_planner() -> ArcPlanner:
    config = Planner(hypotheses=Hypotheses(steering_angles_deg=(0.0, 30.0)), smoothing_samples=2,
                     length=Length(policy="fixed", fixed_m=6.0))
    return ArcPlanner(config, VEHICLE)


def test_smoothed_angle_that_would_hit_an_obstacle_is_not_published() -> None:
    planner = smoothing_planner()
    first = planner.plan(np.array([[5.0, 0.0]]), 3.0)  # straight blocked: only +30 is free
    assert first.chosen_index == 1 and first.advised_road_wheel_angle == pytest.approx(math.radians(30))
    # On the 15 deg arc (the mean of 30 and 0), 5 m along: free for straight, blocked for 15 and 30 deg.
    on_mean_arc = np.array([arc_pose(math.tan(math.radians(15)) / 2.55, 5.0)[:2]])
    second = planner.plan(on_mean_arc, 3.0)
    assert second.chosen_index == 0
    assert second.smoothing_blocked and not second.smoothed
    assert second.advised_road_wheel_angle == 0.0
    # the filter was reset to the chosen angle: the next free cycle publishes the mean of (0, 0)
    third = planner.plan(NONE, 3.0)
    assert third.chosen_index == 0 and third.advised_road_wheel_angle == 0.0


def test_smoothed_angle_is_published_when_free() -> None:
    planner = smoothing_planner()
    planner.plan(np.array([[5.0, 0.0]]), 3.0)
    result = planner.plan(np.array([[40.0, 40.0]]), 3.0)
    assert result.chosen_index == 0 and result.smoothed and not result.smoothing_blocked
    assert result.advised_road_wheel_angle == pytest.approx(math.radians(15))
    assert result.advised_speed_mps == pytest.approx(10 - 9 * 15 / 41.5)


def test_identical_choices_are_not_smoothed_and_cost_no_second_check() -> None:
    """The mean of five equal angles may differ from them in the last bit: that is not a smoothing."""
    config = Planner(hypotheses=Hypotheses(steering_angles_deg=(3.0,)), smoothing_samples=5)
    planner = ArcPlanner(config, VEHICLE)
    angle = float(planner.hypotheses.angles[0])
    assert sum([angle] * 3) / 3 != angle  # the rounding this guards against happens for this angle
    calls = []
    kernel = planner._kernel

    def counting(*args: object) -> object:
        calls.append(args[1].size)  # hypotheses in this call: 1 for the smoothing check
        return kernel(*args)

    planner._kernel = counting
    for _ in range(5):
        result = planner.plan(NONE, 5.0)
        assert result.chosen_index == 0 and not result.smoothed and not result.smoothing_blocked
        assert result.advised_road_wheel_angle == angle  # the chosen angle itself, not its rounded mean
    assert calls == [1] * 5  # one planning call per cycle, no collision check of a "smoothed" angle


def test_smoothing_tolerance_still_smooths_real_differences() -> None:
    planner = smoothing_planner()
    planner.plan(np.array([[5.0, 0.0]]), 3.0)
    result = planner.plan(np.array([[40.0, 40.0]]), 3.0)
    assert result.smoothed and result.advised_road_wheel_angle == pytest.approx(math.radians(15))


_WARM_UP_PROBE = """
import json, math, sys
import numba
import numpy as np
from daemon.core.config.schema import Hypotheses, Length, Planner, Vehicle
from planner import geometry, kernels
from planner.arc_planner import ArcPlanner, lane_segments
from planner.hypotheses import arc_pose

def compiled():
    return {f"{module.__name__}.{name}": sorted(map(str, item.signatures))
            for module in (kernels, geometry) for name, item in vars(module).items()
            if isinstance(item, numba.core.registry.CPUDispatcher)}

config = Planner(hypotheses=Hypotheses(steering_angles_deg=(0.0, 30.0)), smoothing_samples=2,
                 length=Length(policy="fixed", fixed_m=6.0))
planners = [ArcPlanner(config, Vehicle(), mode=mode) for mode in ("swept", "thesis")]
warm = compiled()
ahead = np.array([[5.0, 0.0]])
on_mean_arc = np.array([arc_pose(math.tan(math.radians(15)) / Vehicle().wheelbase_m, 5.0)[:2]])
far = np.array([[40.0, 40.0]])
lines = [np.array([[0.0, 3.0], [20.0, 3.0]])]
flags = []
for planner in planners:
    for cloud, lane in ((ahead, lines), (on_mean_arc, lane_segments(lines)), (ahead, ()), (far, lines)):
        cloud = cloud.copy()
        cloud.flags.writeable = False  # as planner.fusion hands clouds over
        result = planner.plan(cloud, 3.0, lane_lines=lane)
        flags.append([result.smoothed, result.smoothing_blocked])
json.dump({"warm": warm, "after": compiled(), "flags": flags}, sys.stdout)
"""


def test_warm_up_compiles_the_smoothing_check_too() -> None:
    """In a fresh interpreter (nothing compiled by other tests): after the planners' warm-up, cycles that
    smooth, block a smoothed angle and use lane lines add no compiled (or cache-loaded) kernel signature."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    done = subprocess.run([sys.executable, "-c", _WARM_UP_PROBE], cwd=root, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    # per mode: +30 (straight blocked), then 0 with the mean 15 blocked twice, then 0 with the mean 15 free
    assert report["flags"] == [[False, False], [False, True], [False, True], [True, False]] * 2
    assert report["warm"]["planner.kernels.evaluate_swept"] and report["warm"]["planner.kernels.evaluate_thesis"]
    assert report["after"] == report["warm"]


def test_route_attractor_and_errors() -> None:
    pose = AttractorPose.from_route((-5.0, 2.0), (5.0, 2.0), 12.0)
    assert (pose.x, pose.y, pose.heading) == pytest.approx((12.0, 2.0, 0.0))
    diagonal = AttractorPose.from_route((0.0, -1.0), (1.0, 0.0), math.sqrt(2))
    assert (diagonal.x, diagonal.y, diagonal.heading) == pytest.approx((1.5, 0.5, math.pi / 4))
    with pytest.raises(AttractorError):
        AttractorPose.from_route((1.0, 1.0), (1.0, 1.0), 12.0)
    planner = ArcPlanner(Planner(attractor={"mode": "route"}), VEHICLE)
    with pytest.raises(AttractorError, match="waypoints"):
        planner.plan(NONE, 5.0)
    result = planner.plan(NONE, 5.0, route=((-5.0, 2.0), (5.0, 2.0)))
    assert result.attractor.x == pytest.approx(12.0)
    with pytest.raises(PlannerInputError, match=r"\(N, 2\)"):
        planner.plan(np.zeros((4, 3)), 5.0, route=((-5.0, 2.0), (5.0, 2.0)))
    # non-finite rows are dropped, not planned on, and never crash
    ok = planner.plan(np.array([[np.nan, 1.0], [np.inf, 0.0]]), 5.0, route=((-5.0, 2.0), (5.0, 2.0)))
    assert ok.free


def test_warm_up_compiles_every_signature_plan_uses() -> None:
    """After warm-up, no input a cycle can bring (read-only fused clouds, float32, lane lines) compiles anew."""
    from planner.arc_planner import lane_segments

    planner = ArcPlanner(Planner(), VEHICLE)
    thesis = ArcPlanner(Planner(collision_mode="thesis"), VEHICLE)
    cloud = np.random.default_rng(0).uniform(-10, 10, (300, 2))
    cloud.flags.writeable = False  # as planner.fusion hands them over
    lines = [np.array([[0.0, 2.0], [10.0, 2.0]])]
    for each in (planner, thesis):
        each.plan(cloud, 7.0, lane_lines=lines)
        each.plan(cloud, 7.0, lane_lines=lane_segments(lines))
        each.plan(np.zeros((0, 2)), 7.0)
        each.plan(np.array([[3.0, 1.0]], dtype=np.float32), 2.0)
        each.plan(np.asfortranarray(np.array([[3.0, 1.0], [4.0, 2.0]])), 2.0)
    assert len(kernels.evaluate_swept.signatures) == 1
    assert len(kernels.evaluate_thesis.signatures) == 1


def test_result_is_a_snapshot_and_serialises() -> None:
    import json

    planner = ArcPlanner(Planner(), VEHICLE)
    first = planner.plan(np.array([[6.0, 0.0]]), 5.0)
    terms = first.terms.copy()
    planner.plan(NONE, 15.0)
    assert np.array_equal(first.terms, terms)
    data = json.loads(json.dumps(first.to_dict(), allow_nan=False))
    assert len(data["hypotheses"]) == 27 and data["chosen_index"] == first.chosen_index
    assert set(data["hypotheses"][0]) >= {"road_wheel_angle_deg", "length_m", "nodes", "fs", "cl", "dap_m",
                                          "dap_norm", "adap_rad", "adap_norm", "dlo_m", "dlo_norm", "score",
                                          "first_obstacle_m"}


@pytest.mark.kernel_bounds
def test_any_obstacle_array_plans_or_raises_one_typed_error() -> None:
    from hypothesis import given, settings
    from hypothesis import strategies as st
    from hypothesis.extra.numpy import arrays

    planner = ArcPlanner(Planner(), VEHICLE)
    elements = st.floats(allow_nan=True, allow_infinity=True, width=64)

    @settings(max_examples=150, deadline=None)
    @given(arrays(np.float64, st.tuples(st.integers(0, 40), st.sampled_from([2, 2, 2, 3])), elements=elements),
           st.floats(-60, 60) | st.just(float("nan")))
    def check(points: np.ndarray, speed: float) -> None:
        try:
            result = planner.plan(points, speed)
        except PlannerInputError:
            assert points.shape[1] != 2
            return
        assert points.shape[1] == 2 or points.size == 0
        finite = points[np.isfinite(points).all(axis=1)] if points.size else np.zeros((0, 2))
        expected = ArcPlanner(Planner(), VEHICLE, warm_up=False).plan(finite, speed)
        assert result.chosen_index == expected.chosen_index  # non-finite rows change nothing
        assert np.array_equal(result.terms, expected.terms)

    check()
