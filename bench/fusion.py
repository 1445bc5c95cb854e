"""Benchmark: one fusion + free-space cycle of the real car's three lidars.

Inputs: `config/atlascar2.yaml` (two LMS151 at the front corners, the LD-MRS in the middle), synthetic scans of
a road with walls, a parked car and posts (`sim.scenes`: 2 x 541 LMS beams, 740 LD-MRS points, a few
per cent no-echo beams, LD-MRS ground points), 32 different scan sets cycled through, LMS scans 0-20 ms old
and the LD-MRS scan 0-80 ms old at planning time, the car at 8 m/s turning gently (motion compensation on).

Timed per cycle: `ScanFuser.fuse` (transform, filters, motion, azimuth reduction) + `FreeSpaceBuilder.build`
(fans of the free-space polygon and the 500 x 500 occupancy grid). Reported apart: the same cycle with the fans
deferred (`build(cloud, fans=False)`: computed only if read), the shapely union of the fans
(`FreeSpace.polygon`, lazy: built only when read, e.g. by the publisher) and the grid message.

Wall-clock p50/p99 are the figures; on a shared machine the thread's CPU time per cycle (`cpu_p50_us`,
`cpu_p99_us`, the cycle without the time other processes held the core) is printed beside them.

Baseline, same process, same inputs: a straightforward vectorised numpy + shapely implementation of the same
semantics (masks, matrix products, np.arctan2 binning with np.minimum.at, rays sampled with numpy, one shapely
polygon per fan and their union every cycle). Its obstacle cloud and grid are checked equal to the fast path.

    .venv/bin/python bench/fusion.py [--quick] [--cycles N]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import shapely  # noqa: E402

from daemon.core.config import AppConfig, load_config  # noqa: E402
from planner.frames import VehicleMotion, mounting_transform, planar_inverse, pose_change  # noqa: E402
from planner.freespace import FAN_BIN_OFFSET, UNKNOWN_VERTEX_M, FreeSpaceBuilder  # noqa: E402
from planner.fusion import ScanFuser  # noqa: E402
from planner.scans import FLAG_BITS, PolarScan, Scan  # noqa: E402
from sim.scenes import World, ldmrs_scan, lms_scan  # noqa: E402

MS = 1_000_000


def make_inputs(config: AppConfig, sets: int, seed: int = 7) -> list[tuple[list[Scan], int]]:
    rng = np.random.default_rng(seed)
    world = World.road(rng)
    inputs = []
    for k in range(sets):
        plan_ns = 1_000 * MS + k * 20 * MS
        scans: list[Scan] = []
        for name, sensor in config.sensors.items():
            if sensor.kind == "lms1xx":
                scans.append(lms_scan(name, sensor, world, plan_ns - int(rng.uniform(0, 20)) * MS, rng))
            else:
                scans.append(ldmrs_scan(name, sensor, world, plan_ns - int(rng.uniform(0, 80)) * MS, rng))
        inputs.append((scans, plan_ns))
    return inputs


# ------------------------------------------------------------------------------------------------ baseline
class Baseline:
    """The same fusion and free space written the obvious way: numpy per scan, shapely for the polygon."""

    def __init__(self, config: AppConfig, bin_rad: float) -> None:
        self.config = config
        self.names = [name for name, sensor in config.sensors.items() if sensor.enabled]
        self.mount = {name: mounting_transform(config.sensors[name].mounting) for name in self.names}
        vehicle, margin = config.vehicle, config.fusion.self_margin_m
        self.box = (-vehicle.rear_overhang_m - margin, vehicle.front_overhang_m + margin,
                    -vehicle.width_m / 2 - margin, vehicle.width_m / 2 + margin)
        self.drop = sum(FLAG_BITS[name] for name in set(config.fusion.ldmrs_drop_flags))
        self.bin_rad = bin_rad
        grid = config.fusion.grid
        self.cell = grid.cell_m
        self.size = math.ceil(2 * grid.half_extent_m / grid.cell_m - 1e-9)
        self.origin = -self.size * grid.cell_m / 2

    def fan_bin(self, local: np.ndarray, n_bins: int) -> np.ndarray:
        azimuth = np.arctan2(local[:, 1], local[:, 0])
        return np.clip(np.floor((azimuth + math.pi - FAN_BIN_OFFSET) / self.bin_rad).astype(int), 0, n_bins - 1)

    def cycle(self, scans: list[Scan], plan_ns: int, motion: VehicleMotion):
        fusion, lidar_s = self.config.fusion, self.config.freshness.lidar_s
        obstacles, sources, rays, ray_src, ray_ok, origins, headings = [], [], [], [], [], {}, {}
        for scan in scans:
            sensor = self.config.sensors[scan.sensor]
            age = (plan_ns - scan.stamp_ns) * 1e-9
            if abs(age) > lidar_s:
                continue
            rotation, translation = self.mount[scan.sensor]
            if isinstance(scan, PolarScan):
                r = scan.ranges_m
                echo = np.isfinite(r) & (r > 0)
                r = np.where(echo, r, sensor.max_range_m)
                local = np.column_stack([r * np.cos(scan.angles_rad), r * np.sin(scan.angles_rad), np.zeros(len(r))])
                ok = echo & scan.valid & (r >= sensor.min_range_m) & (r <= sensor.max_range_m)
                vehicle = local @ rotation.T + translation
            else:
                distance = np.linalg.norm(scan.xyz_m, axis=1)
                has_ray = distance > 0
                local = scan.xyz_m[has_ray]
                distance = distance[has_ray]
                ok = (scan.valid[has_ray] & (distance >= sensor.min_range_m) & (distance <= sensor.max_range_m)
                      & ((scan.flags[has_ray] & self.drop) == 0))
                vehicle = local @ rotation.T + translation
                ok &= (vehicle[:, 2] >= fusion.min_height_m) & (vehicle[:, 2] <= fusion.max_height_m)
            x, y = vehicle[:, 0], vehicle[:, 1]
            ok &= ~((x >= self.box[0]) & (x <= self.box[1]) & (y >= self.box[2]) & (y <= self.box[3]))
            c, s, bx, by = planar_inverse(*pose_change(motion, age))
            plan = np.column_stack([c * x - s * y + bx, s * x + c * y + by])
            index = self.names.index(scan.sensor)
            origins[index] = np.array([c * translation[0] - s * translation[1] + bx,
                                       s * translation[0] + c * translation[1] + by])
            rx, ry = rotation[0, 0], rotation[1, 0]
            headings[index] = math.atan2(s * rx + c * ry, c * rx - s * ry)
            obstacles.append(plan[ok])
            sources.append(np.full(ok.sum(), index))
            rays.append(plan)
            ray_src.append(np.full(len(plan), index))
            ray_ok.append(ok)
        cloud = np.vstack(obstacles) if obstacles else np.zeros((0, 2))
        source = np.concatenate(sources) if sources else np.zeros(0, int)
        # thesis reduction: nearest per azimuth bin about the vehicle origin
        n_bins = math.ceil(2 * math.pi / fusion.azimuth_bin - 1e-9)
        k = np.minimum(((np.arctan2(cloud[:, 1], cloud[:, 0]) + math.pi) / fusion.azimuth_bin).astype(int), n_bins - 1)
        d2 = (cloud ** 2).sum(axis=1)
        order = np.lexsort((d2, k))
        first = np.ones(len(order), bool)
        first[1:] = k[order][1:] != k[order][:-1]
        kept, kept_src = cloud[order[first]], source[order[first]]
        # fans and their union
        ray_xy, ray_s, ray_good = np.vstack(rays), np.concatenate(ray_src), np.concatenate(ray_ok)
        polygons = []
        fans = {}
        for index, origin in origins.items():
            rel = ray_xy[ray_s == index] - origin
            heading = headings[index]
            nb = math.ceil(2 * math.pi / self.bin_rad - 1e-9)
            rot = np.array([[math.cos(-heading), -math.sin(-heading)], [math.sin(-heading), math.cos(-heading)]])
            local = rel @ rot.T
            kb = self.fan_bin(local, nb)
            best = np.full(nb, np.inf)
            np.minimum.at(best, kb[ray_good[ray_s == index]], (rel ** 2).sum(axis=1)[ray_good[ray_s == index]])
            others = cloud[source != index] - origin
            lo = others @ rot.T
            ko = self.fan_bin(lo, nb)
            present = np.zeros(nb, bool)
            present[kb] = True
            mask = np.isfinite(best[ko])  # only bins where this sensor saw an obstacle itself
            np.minimum.at(best, ko[mask], (others ** 2).sum(axis=1)[mask])
            bins = np.nonzero(present)[0]
            radius = np.where(np.isfinite(best[bins]), np.sqrt(best[bins]), UNKNOWN_VERTEX_M)
            a0 = heading - math.pi + FAN_BIN_OFFSET + bins * self.bin_rad
            a1 = heading - math.pi + np.minimum(FAN_BIN_OFFSET + (bins + 1) * self.bin_rad, 2 * math.pi)
            angles = np.column_stack([a0, a1]).ravel()
            radii = np.repeat(radius, 2)
            ring = np.vstack([origin, origin + np.column_stack([radii * np.cos(angles), radii * np.sin(angles)])])
            fans[index] = ring
            polygons.append(shapely.Polygon(ring))
        polygon = shapely.union_all(polygons)
        # grid: the same DDA samples, generated with numpy
        cells = np.full((self.size, self.size), -1, np.int8)
        starts = np.array([origins[int(i)] for i in kept_src]).reshape(-1, 2)
        a = (starts - self.origin) / self.cell
        b = (kept - self.origin) / self.cell
        h = self.size - 1e-9
        for (ox, oy), (ex, ey) in zip(a, b):
            t0, t1 = _clip(ox, oy, ex, ey, h, h)
            if t0 > t1:
                continue
            sx, sy = ox + t0 * (ex - ox), oy + t0 * (ey - oy)
            fx, fy = ox + t1 * (ex - ox), oy + t1 * (ey - oy)
            crossed = max(abs(int(fx) - int(sx)), abs(int(fy) - int(sy)))
            steps = crossed + (1 if t1 < 1.0 else 0)
            i = np.arange(steps)
            cells[(sy + i * ((fy - sy) / max(crossed, 1))).astype(int),
                  (sx + i * ((fx - sx) / max(crossed, 1))).astype(int)] = 0
        inside = np.all((b >= 0) & (b < self.size), axis=1)
        cells[b[inside, 1].astype(int), b[inside, 0].astype(int)] = 100
        return kept, cells, fans, polygon


def _clip(ox: float, oy: float, ex: float, ey: float, hx: float, hy: float) -> tuple[float, float]:
    t0, t1 = 0.0, 1.0
    dx, dy = ex - ox, ey - oy
    for p, q in ((-dx, ox), (dx, hx - ox), (-dy, oy), (dy, hy - oy)):
        if p == 0.0:
            if q < 0.0:
                return 1.0, 0.0
        else:
            t = q / p
            if p < 0.0:
                t0 = max(t0, t)
            else:
                t1 = min(t1, t)
    return t0, t1


def percentiles(samples_ns: list[int]) -> tuple[float, float]:
    p50, p99 = np.percentile(np.asarray(samples_ns) / 1000.0, [50, 99])
    return float(p50), float(p99)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a short run (2,000 cycles, 200 baseline cycles)")
    parser.add_argument("--cycles", type=int, default=None, help="timed fast-path cycles (default 20,000)")
    args = parser.parse_args()
    cycles = args.cycles or (2_000 if args.quick else 20_000)
    baseline_cycles = 200 if args.quick else 500

    config = load_config(ROOT / "config" / "atlascar2.yaml")
    motion = VehicleMotion.from_road_wheel_angle(8.0, math.radians(4.0), config.vehicle.wheelbase_m)
    inputs = make_inputs(config, 32)
    fuser = ScanFuser.from_config(config)
    builder = FreeSpaceBuilder.from_config(config)
    started = time.perf_counter()
    fuser.warm_up()
    builder.warm_up(fuser.fuse(*inputs[0], motion))
    warm_s = time.perf_counter() - started
    baseline = Baseline(config, builder.polygon_bin_rad)

    # same answers first: obstacle cloud, grid and fans
    for scans, plan_ns in inputs[:8]:
        cloud = fuser.fuse(scans, plan_ns, motion)
        space = builder.build(cloud)
        kept, cells, fans, polygon = baseline.cycle(scans, plan_ns, motion)
        assert np.allclose(np.sort(cloud.points_xy, axis=0), np.sort(kept, axis=0), atol=1e-9), "clouds differ"
        differing = int((cells != space.grid.cells).sum())
        assert differing <= 2, f"grids differ in {differing} cells"
        for index, ring in fans.items():
            assert np.allclose(space.fans[index], ring, atol=1e-6), "fans differ"
        assert abs(space.polygon.area - polygon.area) < 1e-6 * polygon.area

    fast_ns, fuse_ns, space_ns, cpu_ns = [], [], [], []
    for i in range(cycles):
        scans, plan_ns = inputs[i % len(inputs)]
        c0 = time.thread_time_ns()
        t0 = time.perf_counter_ns()
        cloud = fuser.fuse(scans, plan_ns, motion)
        t1 = time.perf_counter_ns()
        builder.build(cloud)
        t2 = time.perf_counter_ns()
        cpu_ns.append(time.thread_time_ns() - c0)
        fast_ns.append(t2 - t0)
        fuse_ns.append(t1 - t0)
        space_ns.append(t2 - t1)
    deferred_ns = []  # the same cycle with the fans deferred (built only if read): fusion + grid
    for i in range(min(cycles, 5_000)):
        scans, plan_ns = inputs[i % len(inputs)]
        t0 = time.perf_counter_ns()
        builder.build(fuser.fuse(scans, plan_ns, motion), fans=False)
        deferred_ns.append(time.perf_counter_ns() - t0)
    base_ns = []
    for i in range(baseline_cycles):
        scans, plan_ns = inputs[i % len(inputs)]
        t0 = time.perf_counter_ns()
        baseline.cycle(scans, plan_ns, motion)
        base_ns.append(time.perf_counter_ns() - t0)
    union_ns, message_ns, message_bytes = [], [], 0
    for i in range(200):
        scans, plan_ns = inputs[i % len(inputs)]
        space = builder.build(fuser.fuse(scans, plan_ns, motion))
        t0 = time.perf_counter_ns()
        _ = space.polygon  # built lazily: this is what is timed
        t1 = time.perf_counter_ns()
        message = space.grid.to_bytes()
        t2 = time.perf_counter_ns()
        union_ns.append(t1 - t0)
        message_ns.append(t2 - t1)
        message_bytes = len(message)

    p50, p99 = percentiles(fast_ns)
    b50, b99 = percentiles(base_ns)
    figures = {
        "bench": "fusion", "cycles": cycles, "points_in": sum(len(s) for s in inputs[0][0]),
        "points_after_reduction": len(fuser.fuse(*inputs[0], motion)),
        "p50_us": round(p50, 1), "p99_us": round(p99, 1),
        "cpu_p50_us": round(percentiles(cpu_ns)[0], 1), "cpu_p99_us": round(percentiles(cpu_ns)[1], 1),
        "fuse_p50_us": round(percentiles(fuse_ns)[0], 1), "fuse_p99_us": round(percentiles(fuse_ns)[1], 1),
        "deferred_fans_p50_us": round(percentiles(deferred_ns)[0], 1),
        "deferred_fans_p99_us": round(percentiles(deferred_ns)[1], 1),
        "freespace_p50_us": round(percentiles(space_ns)[0], 1),
        "freespace_p99_us": round(percentiles(space_ns)[1], 1),
        "baseline_p50_us": round(b50, 1), "baseline_p99_us": round(b99, 1),
        "ratio_vs_baseline": round(b50 / p50, 1),
        "polygon_union_p50_us": round(percentiles(union_ns)[0], 1),
        "grid_message_p50_us": round(percentiles(message_ns)[0], 1), "grid_message_bytes": message_bytes,
        "warm_up_s": round(warm_s, 2),
    }
    print(f"fusion + free space, {cycles} cycles of {figures['points_in']} points "
          f"({figures['points_after_reduction']} after reduction):")
    print(f"  fast path  p50 {p50:8.1f} us  p99 {p99:8.1f} us   (fuse p50 {figures['fuse_p50_us']} us, "
          f"fans + grid p50 {figures['freespace_p50_us']} us)")
    print(f"  fast path, this thread's CPU time: p50 {figures['cpu_p50_us']} us  p99 {figures['cpu_p99_us']} us "
          f"(wall time minus preemption by other processes on a shared machine)")
    print(f"  fans deferred (fusion + grid only): p50 {figures['deferred_fans_p50_us']} us  "
          f"p99 {figures['deferred_fans_p99_us']} us")
    print(f"  baseline   p50 {b50:8.1f} us  p99 {b99:8.1f} us   ({baseline_cycles} cycles)   "
          f"ratio {figures['ratio_vs_baseline']}x")
    print(f"  lazy polygon union p50 {figures['polygon_union_p50_us']} us; grid message "
          f"{message_bytes} bytes in {figures['grid_message_p50_us']} us (zlib level 1)")
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
