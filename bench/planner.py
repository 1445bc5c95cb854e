"""Benchmark: one whole planning cycle (fusion, azimuth reduction, free-space polygon and grid, planning).

Inputs are synthetic scans of a road (walls 4 m left and 3.5 m right, a box 9 m ahead on the right half of
the lane, a parked car on the right, a side road and a wall across the far end) ray-cast from the real
mountings of config/atlascar2.yaml: 2 x 541 LMS151 beams (270 deg at 0.5 deg) and 740 LD-MRS points
(4 layers x 185), range noise sigma 1 cm, 64 noise variants cycled, the speed varying from 6.5 to 8.5 m/s so
the arcs are rebuilt every cycle (and the choice changes with their length).

Timed: `ScanFuser.fuse` (transforms, filters, motion compensation, azimuth reduction) ->
`FreeSpaceBuilder.build` (the free-space polygon's rings, one fan per sensor, and the occupancy grid) ->
`ArcPlanner.plan`, for 27 hypotheses (the thesis's set) and for 81 (1 deg steps). `FreeSpace.polygon`, the
shapely union of the fans, is built lazily on first access and is timed separately. The
baseline is `planner.reference.ShapelyPlanner` (the same algorithm with shapely polygons of the swept
footprints) after the same fusion and free space, run in the same process on the same inputs; both must
choose the same hypothesis in every baseline cycle.

    .venv/bin/python bench/planner.py            # 10,000 cycles per set, 200 baseline cycles
    .venv/bin/python bench/planner.py --quick    # 1,000 and 30

Ends with one JSON line of the figures.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from daemon.core.config import load_config  # noqa: E402
from daemon.core.config.schema import AppConfig, Hypotheses  # noqa: E402
from planner.arc_planner import ArcPlanner, lane_segments  # noqa: E402
from planner.attractor import AttractorPose  # noqa: E402
from planner.frames import VehicleMotion, mounting_transform  # noqa: E402
from planner.freespace import FreeSpaceBuilder  # noqa: E402
from planner.fusion import ScanFuser  # noqa: E402
from planner.reference import ShapelyPlanner  # noqa: E402
from planner.scans import PointScan, PolarScan  # noqa: E402

VARIANTS = 64
CYCLE_NS = 20_000_000
ATTRACTOR = AttractorPose(12.0, 0.25, 0.0)
CENTRE_LINE = lane_segments([np.array([[-5.0, 0.25], [20.0, 0.25], [60.0, 0.25]])])  # converted once


def road_segments() -> np.ndarray:
    """(M, 4) wall segments in the vehicle frame at the planning instant."""
    walls = [
        [(-10, 4.0), (16, 4.0)], [(16, 4.0), (16, 12.0)], [(22, 12.0), (22, 4.0)], [(22, 4.0), (60, 4.0)],
        [(-10, -3.5), (60, -3.5)], [(60, -3.5), (60, 4.0)],                                     # right, far end
        [(13, -3.4), (17, -3.4)], [(17, -3.4), (17, -1.7)], [(17, -1.7), (13, -1.7)], [(13, -1.7), (13, -3.4)],
        [(9, -1.2), (11, -1.2)], [(11, -1.2), (11, 0.0)], [(11, 0.0), (9, 0.0)], [(9, 0.0), (9, -1.2)],
    ]
    return np.array([[*a, *b] for a, b in walls], dtype=np.float64)


def cast(origin: np.ndarray, directions: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Range along each unit direction (K, 2) from `origin` to the nearest segment; inf where none."""
    p = segments[:, :2] - origin
    e = segments[:, 2:] - segments[:, :2]
    dx, dy = directions[:, 0:1], directions[:, 1:2]
    denom = dx * e[:, 1] - dy * e[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (p[:, 0] * e[:, 1] - p[:, 1] * e[:, 0]) / denom
        u = (p[:, 0] * dy - p[:, 1] * dx) / denom
    hit = (denom != 0) & (t > 0) & (u >= 0) & (u <= 1)
    return np.where(hit, t, np.inf).min(axis=1)


def synthetic_scans(config: AppConfig, rng: np.random.Generator) -> list[tuple[list, int]]:
    """VARIANTS sets of (scans, plan_ns): LMS scans 10 ms old, the LD-MRS scan 40 ms old."""
    segments = road_segments()
    lms_angles = np.radians(np.arange(-135.0, 135.0 + 1e-9, 0.5))
    ld_az = np.radians(np.linspace(46.0, -46.0, 185))
    ld_el = np.radians([-1.2, -0.4, 0.4, 1.2])
    variants = []
    for variant in range(VARIANTS):
        plan_ns = (variant + 10) * CYCLE_NS
        scans: list = []
        for name, sensor in config.sensors.items():
            rotation, translation = mounting_transform(sensor.mounting)
            origin = translation[:2]
            if sensor.kind == "lms1xx":
                world = rotation[:2, :2] @ np.vstack([np.cos(lms_angles), np.sin(lms_angles)])
                ranges = cast(origin, world.T, segments) + rng.normal(0, 0.01, lms_angles.size)
                valid = np.isfinite(ranges) & (ranges < sensor.max_range_m)
                scans.append(PolarScan(name, np.where(valid, ranges, 0.0), lms_angles, valid,
                                       plan_ns - 10_000_000))
            else:
                az = np.tile(ld_az, ld_el.size)
                el = np.repeat(ld_el, ld_az.size)
                local = np.column_stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
                flat = (rotation @ local.T).T[:, :2]
                flat /= np.linalg.norm(flat, axis=1, keepdims=True)
                ranges = cast(origin, flat, segments) / np.cos(el) + rng.normal(0, 0.01, az.size)
                valid = np.isfinite(ranges)
                xyz = np.where(valid[:, None], local * np.where(valid, ranges, 0.0)[:, None], 0.0)
                scans.append(PointScan(name, xyz, np.zeros(az.size, np.uint8), valid, plan_ns - 40_000_000,
                                       layer=np.repeat(np.arange(4, dtype=np.uint8), ld_az.size)))
        variants.append((scans, plan_ns))
    return variants


def speed_at(cycle: int) -> float:
    return 7.5 + 1.0 * math.sin(cycle / 50.0)


class Cycle:
    """Fusion and free space shared by the fast path and the baseline."""

    def __init__(self, config: AppConfig) -> None:
        self.fuser = ScanFuser.from_config(config)
        self.free = FreeSpaceBuilder.from_config(config)
        self.wheelbase = config.vehicle.wheelbase_m
        self.free.warm_up(self.fuser.warm_up())  # no compilation inside the timed cycles

    def perceive(self, scans: list, plan_ns: int, speed: float, steering: float) -> tuple[object, object]:
        cloud = self.fuser.fuse(scans, plan_ns, VehicleMotion.from_road_wheel_angle(speed, steering, self.wheelbase))
        free = self.free.build(cloud, grid=True)  # free-space fans (the polygon's rings) and the grid
        return cloud, free


def run_fast(cycle: Cycle, planner: ArcPlanner, variants: list, cycles: int) -> dict[str, np.ndarray]:
    total = np.empty(cycles)
    planning = np.empty(cycles)
    cpu = np.empty(cycles)
    steering = 0.0
    chosen: list[int | None] = []
    steerings: list[float] = []
    for i in range(cycles):
        scans, plan_ns = variants[i % VARIANTS]
        speed = speed_at(i)
        c0 = time.thread_time_ns()
        t0 = time.perf_counter_ns()
        cloud, _ = cycle.perceive(scans, plan_ns, speed, steering)
        t1 = time.perf_counter_ns()
        result = planner.plan(cloud.points_xy, speed, attractor=ATTRACTOR, lane_lines=CENTRE_LINE)
        t2 = time.perf_counter_ns()
        cpu[i] = time.thread_time_ns() - c0
        total[i] = t2 - t0
        planning[i] = t2 - t1
        chosen.append(result.chosen_index)
        steerings.append(steering)
        steering = result.advised_road_wheel_angle or 0.0  # the motion model of the next cycle's fusion
    return {"total": total / 1e3, "planning": planning / 1e3, "cpu": cpu / 1e3,
            "chosen": np.array(chosen, dtype=object), "steering": steerings}


def run_baseline(cycle: Cycle, planner: ShapelyPlanner, variants: list, cycles: int,
                 steerings: list[float]) -> dict[str, np.ndarray]:
    """The same cycles as `run_fast` (same scans, speeds and motion), planned by the shapely baseline."""
    total = np.empty(cycles)
    planning = np.empty(cycles)
    chosen = []
    for i in range(cycles):
        scans, plan_ns = variants[i % VARIANTS]
        speed = speed_at(i)
        t0 = time.perf_counter_ns()
        cloud, _ = cycle.perceive(scans, plan_ns, speed, steerings[i])
        t1 = time.perf_counter_ns()
        index, _ = planner.plan(cloud.points_xy, speed, ATTRACTOR, CENTRE_LINE)
        t2 = time.perf_counter_ns()
        total[i] = t2 - t0
        planning[i] = t2 - t1
        chosen.append(index)
    return {"total": total / 1e3, "planning": planning / 1e3, "chosen": np.array(chosen, dtype=object)}


def pct(values: np.ndarray, q: float) -> float:
    return round(float(np.percentile(values, q)), 1)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="1,000 cycles and 30 baseline cycles")
    parser.add_argument("--cycles", type=int, default=None, help="timed cycles per hypothesis set")
    parser.add_argument("--baseline-cycles", type=int, default=None, help="shapely baseline cycles (>= 200)")
    args = parser.parse_args()
    cycles = args.cycles or (1_000 if args.quick else 10_000)
    baseline_cycles = args.baseline_cycles or (30 if args.quick else 200)

    config = load_config(ROOT / "config" / "atlascar2.yaml")
    variants = synthetic_scans(config, np.random.default_rng(2018))
    cycle = Cycle(config)
    sample_cloud, _ = cycle.perceive(*variants[0], speed_at(0), 0.0)
    points_in = sum(len(scan) for scan in variants[0][0])
    print(f"scene: {points_in} lidar returns -> {len(sample_cloud.all_points_xy)} obstacle points -> "
          f"{len(sample_cloud)} after the {math.degrees(config.fusion.azimuth_bin):.1f} deg azimuth reduction")

    load = os.getloadavg()[0]
    print(f"machine: {os.cpu_count()} CPUs, load average {load:.2f} (wall-clock figures suffer on a shared "
          f"machine; thread CPU time does less)")
    figures: dict[str, object] = {"bench": "planner", "load_average": round(load, 2), "points_in": points_in,
                                  "points_planned": len(sample_cloud), "cycles": cycles}
    sets = {"27": config.planner,
            "81": config.planner.model_copy(update={"hypotheses": Hypotheses(steering_step_deg=1.0,
                                                                             steering_max_deg=40.0)})}
    for label, planner_config in sets.items():
        start = time.perf_counter()
        planner = ArcPlanner(planner_config, config.vehicle)
        warm = time.perf_counter() - start
        assert len(planner.hypotheses) == int(label)
        fast = run_fast(cycle, planner, variants, cycles)
        reference = ShapelyPlanner(planner_config, config.vehicle)
        slow = run_baseline(cycle, reference, variants, baseline_cycles, fast["steering"])
        fast_choice = fast["chosen"][:baseline_cycles]
        same = int(sum(a == b for a, b in zip(fast_choice, slow["chosen"])))
        ratio = float(np.median(slow["total"]) / np.median(fast["total"][:baseline_cycles]))
        planning_ratio = float(np.median(slow["planning"]) / np.median(fast["planning"][:baseline_cycles]))
        choices = Counter("none" if c is None else f"{math.degrees(planner.hypotheses.angles[c]):+.0f}"
                          for c in fast["chosen"])
        print(f"{label} hypotheses (warm-up {warm:.2f} s), {cycles} cycles: full cycle p50 {pct(fast['total'], 50)} "
              f"us, p99 {pct(fast['total'], 99)} us (thread CPU time p50 {pct(fast['cpu'], 50)} us, p99 "
              f"{pct(fast['cpu'], 99)} us); planning alone p50 {pct(fast['planning'], 50)} us, "
              f"p99 {pct(fast['planning'], 99)} us")
        print(f"  chosen (deg: cycles): {dict(sorted(choices.items()))}")
        print(f"  shapely baseline, {baseline_cycles} cycles: full cycle p50 {pct(slow['total'], 50)} us "
              f"(planning {pct(slow['planning'], 50)} us); ratio {ratio:.0f}x full cycle, {planning_ratio:.0f}x "
              f"planning; same choice in {same}/{baseline_cycles} cycles")
        assert same == baseline_cycles, "the fast planner and the shapely baseline chose differently"
        suffix = "" if label == "27" else "_81"
        figures.update({f"p50_us{suffix}": pct(fast["total"], 50), f"p99_us{suffix}": pct(fast["total"], 99),
                        f"cpu_p50_us{suffix}": pct(fast["cpu"], 50), f"cpu_p99_us{suffix}": pct(fast["cpu"], 99),
                        f"planning_p50_us{suffix}": pct(fast["planning"], 50),
                        f"planning_p99_us{suffix}": pct(fast["planning"], 99),
                        f"baseline_p50_us{suffix}": pct(slow["total"], 50),
                        f"ratio_vs_baseline{suffix}": round(ratio, 1),
                        f"planning_ratio_vs_baseline{suffix}": round(planning_ratio, 1),
                        f"same_choice{suffix}": f"{same}/{baseline_cycles}"})
    thesis = ArcPlanner(config.planner.model_copy(update={"collision_mode": "thesis"}), config.vehicle)
    thesis_run = run_fast(cycle, thesis, variants, min(cycles, 2000))
    print(f"thesis collision mode, 27 hypotheses, {len(thesis_run['total'])} cycles: full cycle p50 "
          f"{pct(thesis_run['total'], 50)} us, p99 {pct(thesis_run['total'], 99)} us; planning alone p50 "
          f"{pct(thesis_run['planning'], 50)} us")
    figures.update({"thesis_p50_us": pct(thesis_run["total"], 50), "thesis_p99_us": pct(thesis_run["total"], 99)})
    perception = np.empty(min(cycles, 2000))
    for i in range(perception.size):
        t0 = time.perf_counter_ns()
        cycle.perceive(*variants[i % VARIANTS], speed_at(i), 0.0)
        perception[i] = (time.perf_counter_ns() - t0) / 1e3
    union = np.empty(min(cycles, 100))
    for i in range(union.size):
        _, free = cycle.perceive(*variants[i % VARIANTS], speed_at(i), 0.0)
        t0 = time.perf_counter_ns()
        _ = free.polygon  # shapely union of the fans, built lazily on first access
        union[i] = (time.perf_counter_ns() - t0) / 1e3
    print(f"fusion + free-space fans + grid alone: p50 {pct(perception, 50)} us, p99 {pct(perception, 99)} us; "
          f"the lazy shapely union FreeSpace.polygon (not in the cycle figures): p50 {pct(union, 50)} us")
    figures.update({"perception_p50_us": pct(perception, 50), "perception_p99_us": pct(perception, 99),
                    "polygon_union_p50_us": pct(union, 50)})
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
