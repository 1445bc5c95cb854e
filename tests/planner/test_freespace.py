"""Free space: occupancy grid semantics, the fan polygon, and the grid message."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import example, given, settings
from hypothesis import strategies as st

from daemon.core.config import AppConfig
from planner.freespace import FAN_BIN_OFFSET, FREE, OCCUPIED, UNKNOWN, FreeSpaceBuilder, GridDecodeError, OccupancyGrid
from planner.fusion import ScanFuser
from planner.scans import PointScan, PolarScan

LMS_XY = (3.0, 0.05)  # off the cell boundaries, so a ray at angle 0 runs inside one row of cells


def config(half_extent_m: float = 50.0, azimuth_bin_deg: float = 0.0, **extra: dict) -> AppConfig:
    return AppConfig.model_validate({
        "sensors": {"lms": {"kind": "lms1xx", "host": "127.0.0.1",
                            "mounting": {"x": LMS_XY[0], "y": LMS_XY[1], "z": 0.5}},
                    "ldmrs": {"kind": "ldmrs", "host": "127.0.0.1", "mounting": {"x": 3.1, "y": 0.03, "z": 0.4}},
                    **extra},
        "fusion": {"azimuth_bin_deg": azimuth_bin_deg, "grid": {"cell_m": 0.2, "half_extent_m": half_extent_m}}})


def lms(ranges: list[float] | np.ndarray, angles_deg: list[float] | np.ndarray) -> PolarScan:
    ranges = np.asarray(ranges, dtype=float)
    return PolarScan("lms", ranges, np.radians(np.asarray(angles_deg, dtype=float)), ranges > 0, 0)


def build(cfg: AppConfig, *scans: PolarScan | PointScan):
    cloud = ScanFuser.from_config(cfg).fuse(list(scans), 0, None)
    return cloud, FreeSpaceBuilder.from_config(cfg).build(cloud)


def along(start: tuple[float, float], end: tuple[float, float], fractions: np.ndarray) -> np.ndarray:
    return np.asarray(start) + np.outer(fractions, np.subtract(end, start))


# ---------------------------------------------------------------------------------------------------- grid
def test_grid_free_along_the_ray_occupied_at_its_end_unknown_elsewhere() -> None:
    _, space = build(config(), lms([10.0], [0.0]))
    grid = space.grid
    end = (LMS_XY[0] + 10.0, LMS_XY[1])
    assert grid.shape == (500, 500) and grid.cells.dtype == np.int8
    for x, y in along(LMS_XY, end, np.linspace(0.0, 0.97, 60)):
        assert grid.value_at(x, y) == FREE
    assert grid.value_at(*end) == OCCUPIED
    assert grid.value_at(end[0] + 0.3, end[1]) == UNKNOWN  # beyond the obstacle
    assert grid.value_at(8.0, 1.0) == UNKNOWN and grid.value_at(8.0, -0.5) == UNKNOWN  # beside the ray
    assert grid.value_at(-60.0, 0.0) == UNKNOWN  # outside the grid
    values, counts = np.unique(grid.cells, return_counts=True)
    assert dict(zip(values.tolist(), counts.tolist()))[OCCUPIED] == 1
    assert dict(zip(values.tolist(), counts.tolist()))[FREE] == 50  # 10 m of 0.2 m cells, the end excluded


def test_no_echo_and_sub_minimum_rays_stay_unknown() -> None:
    _, space = build(config(), lms([12.0, 0.0, 0.3, 60.0], [0.0, 30.0, -30.0, 60.0]))
    grid = space.grid
    for angle in (30.0, -30.0, 60.0):
        direction = (math.cos(math.radians(angle)), math.sin(math.radians(angle)))
        for distance in np.arange(1.0, 45.0, 0.5):
            x, y = LMS_XY[0] + distance * direction[0], LMS_XY[1] + distance * direction[1]
            assert grid.value_at(x, y) == UNKNOWN, (angle, distance)
    assert (grid.cells == OCCUPIED).sum() == 1


def test_a_ray_past_the_grid_edge_is_free_to_the_edge_and_occupies_nothing() -> None:
    _, space = build(config(half_extent_m=6.0), lms([20.0, 4.0], [0.0, 90.0]))
    grid = space.grid
    assert grid.value_at(5.9, LMS_XY[1]) == FREE  # the edge cell
    assert (grid.cells == OCCUPIED).sum() == 1  # only the 4 m ray's end
    assert grid.value_at(LMS_XY[0], LMS_XY[1] + 4.0) == OCCUPIED


def test_occupied_wins_over_a_ray_that_passes_through_the_cell() -> None:
    # LD-MRS at (3.1, 0.03) sees a post at 6 m; the LMS ray from (3.0, 0.05) passes the post's cell to 15 m
    post = (3.1 + 6.0, 0.03)
    cloud, space = build(config(), lms([15.0], [0.0]),
                         PointScan("ldmrs", np.array([[6.0, 0.0, 0.0]]), np.zeros(1, np.uint8), np.ones(1, bool), 0))
    assert len(cloud) == 2
    assert space.grid.value_at(*post) == OCCUPIED
    assert space.grid.value_at(3.0 + 15.0, 0.05) == OCCUPIED


def distance_to_segments(points: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    d = ends - starts
    rel = points[:, None, :] - starts[None, :, :]
    t = np.clip((rel * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-300), 0.0, 1.0)
    closest = starts[None] + t[..., None] * d[None]
    return np.linalg.norm(points[:, None, :] - closest, axis=-1).min(axis=1)


@pytest.mark.kernel_bounds
@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_random_rays_mark_only_cells_they_cross_and_leave_no_gaps(seed: int) -> None:
    rng = np.random.default_rng(seed)
    count = int(rng.integers(1, 40))
    cfg = config(half_extent_m=8.0)
    ranges = rng.uniform(0.6, 14.0, count)
    angles = rng.uniform(-135.0, 135.0, count)
    cloud, space = build(cfg, lms(ranges, angles))
    grid = space.grid
    origin = cloud.origins_xy[cloud.sensors.index("lms")]
    ends = cloud.points_xy
    rows, cols = np.nonzero(grid.cells != UNKNOWN)
    if len(ends) == 0:  # every point filtered (e.g. inside the car's own footprint): nothing may be marked
        assert len(rows) == 0
        return
    centres = np.column_stack([grid.origin_xy[0] + (cols + 0.5) * 0.2, grid.origin_xy[1] + (rows + 0.5) * 0.2])
    # a marked cell is crossed by some ray: its centre is within half a diagonal of the segment
    starts = np.repeat(origin[None], len(ends), axis=0)
    assert np.all(distance_to_segments(centres, starts, ends) <= 0.2 * math.sqrt(0.5) + 1e-9)
    # occupied cells are exactly the end cells inside the grid
    inside = np.all(np.abs(ends) < 8.0, axis=1)
    expected = {grid.cell_of(*end) for end in ends[inside]}
    assert set(zip(*np.nonzero(grid.cells == OCCUPIED))) == expected
    # no gaps: every point of every ray (clipped to the grid) has a marked cell within one cell
    for end in ends:
        for x, y in along(origin, end, np.linspace(0.0, 1.0, 200)):
            cell = grid.cell_of(x, y)
            if cell is None:
                break
            r, c = cell
            assert (grid.cells[max(r - 1, 0):r + 2, max(c - 1, 0):c + 2] != UNKNOWN).any()


# ------------------------------------------------------------------------------------------------- polygon
def test_fan_contains_the_free_rays_and_no_obstacle() -> None:
    rng = np.random.default_rng(1)
    angles = np.linspace(-135, 135, 541)
    ranges = rng.uniform(1.0, 30.0, 541)
    ranges[rng.random(541) < 0.2] = 0.0  # no echo
    cloud, space = build(config(azimuth_bin_deg=0.6), lms(ranges, angles))
    polygon = space.polygon
    assert polygon.is_valid and polygon.geom_type == "Polygon"
    fan = space.fans[space.sensors.index("lms")]
    assert shapely.Polygon(fan).is_valid
    obstacles = cloud.all_points_xy
    assert not space.contains_xy(obstacles[:, 0], obstacles[:, 1]).any()
    origin = np.array(LMS_XY)
    rel = obstacles - origin
    distance = np.hypot(rel[:, 0], rel[:, 1])
    bins = np.floor((np.arctan2(rel[:, 1], rel[:, 0]) + math.pi - FAN_BIN_OFFSET) / math.radians(0.6)).astype(int)
    for end, k in zip(obstacles, bins):  # every obstacle ray is free up to its bin's nearest obstacle
        nearest = distance[bins == k].min()
        direction = (end - origin) / np.linalg.norm(end - origin)
        inner = origin + direction * np.linspace(0.05, nearest - 0.01, 20)[:, None]
        assert space.contains_xy(inner[:, 0], inner[:, 1]).all()
        outer = origin + direction * (nearest + 0.01)
        assert not space.contains_xy(outer[0], outer[1])


def test_polygon_boundary_runs_back_to_the_sensor_along_no_echo_rays() -> None:
    angles = np.arange(-90.0, 90.5, 0.5)
    ranges = np.where(np.abs(angles) < 20.0, 0.0, 15.0)  # a 40 deg no-echo gap straight ahead
    _, space = build(config(azimuth_bin_deg=0.6), lms(ranges, angles))
    for distance in (0.3, 1.0, 5.0, 14.0):
        assert not space.contains_xy(LMS_XY[0] + distance, LMS_XY[1])
    direction = (math.cos(math.radians(45.0)), math.sin(math.radians(45.0)))
    assert space.contains_xy(LMS_XY[0] + 10.0 * direction[0], LMS_XY[1] + 10.0 * direction[1])


def test_low_obstacle_seen_by_one_sensor_is_outside_every_fan() -> None:
    # the LMS sees 20 m free straight ahead; the LD-MRS sees a low box at 8 m the LMS's plane passes over
    cloud, space = build(config(azimuth_bin_deg=0.6), lms(np.full(181, 20.0), np.linspace(-45, 45, 181)),
                         PointScan("ldmrs", np.array([[8.0, 0.0, 0.0]]), np.zeros(1, np.uint8), np.ones(1, bool), 0))
    box = cloud.all_points_xy[cloud.all_points_sensor == cloud.sensors.index("ldmrs")][0]
    assert not space.contains_xy(box[0], box[1])
    assert not space.contains_xy(box[0] + 2.0, box[1])  # nor behind it, along the LMS's ray through it
    assert space.contains_xy(box[0] - 1.0, box[1])


def test_unused_sensor_has_an_empty_fan_and_no_scans_give_an_empty_polygon() -> None:
    _cloud, space = build(config(), lms([5.0, 5.0, 5.0], [-1.0, 0.0, 1.0]))
    assert space.fans[space.sensors.index("ldmrs")].shape == (0, 2)
    _, empty = build(config())
    assert empty.polygon.is_empty and not empty.contains_xy(5.0, 0.0)
    assert (empty.grid.cells == UNKNOWN).all()


def test_free_space_is_frozen() -> None:
    _, space = build(config(), lms([5.0], [0.0]))
    with pytest.raises(ValueError):
        space.grid.cells[0, 0] = FREE
    with pytest.raises(ValueError):
        space.fans[0][0, 0] = 1.0


# -------------------------------------------------------------------------------------------- grid message
@pytest.mark.parametrize("compress", [True, False])
def test_grid_message_round_trip(compress: bool) -> None:
    _, space = build(config(), lms([10.0, 7.0], [0.0, 45.0]))
    data = space.grid.to_bytes(compress=compress)
    back = OccupancyGrid.from_bytes(data)
    assert np.array_equal(back.cells, space.grid.cells)
    assert (back.cell_m, back.origin_xy, back.stamp_ns) == (0.2, (-50.0, -50.0), 0)
    if compress:
        assert len(data) < space.grid.cells.size / 20


@settings(max_examples=200, deadline=None)
@given(data=st.binary(max_size=120), cut=st.integers(0, 200))
def test_grid_message_garbage_gives_one_typed_error(data: bytes, cut: int) -> None:
    good = OccupancyGrid(np.zeros((3, 4), np.int8), 0.5, (-1.0, -1.0), 7).to_bytes()
    for candidate in (data, good[:cut], good[:48] + data, b"A2OG" + data):
        try:
            grid = OccupancyGrid.from_bytes(candidate)
        except GridDecodeError:
            continue
        assert grid.cells.size == grid.shape[0] * grid.shape[1]


def test_another_sensors_obstacle_does_not_turn_a_no_echo_bin_free() -> None:
    # the LMS gets no echo straight ahead; the LD-MRS sees a wall 10 m ahead: the LMS's fan must stay
    # closed there (its own beams said nothing), the LD-MRS's fan alone covers the 10 m it saw
    angles = np.arange(-90.0, 90.5, 0.5)
    ranges = np.where(np.abs(angles) < 10.0, 0.0, 6.0)
    wall = np.column_stack([np.full(41, 10.0), np.linspace(-1.0, 1.0, 41), np.zeros(41)])
    _cloud, space = build(config(azimuth_bin_deg=0.6), lms(ranges, angles),
                         PointScan("ldmrs", wall, np.zeros(41, np.uint8), np.ones(41, bool), 0))
    lms_fan = shapely.Polygon(space.fans[space.sensors.index("lms")])
    assert not lms_fan.contains(shapely.Point(LMS_XY[0] + 5.0, LMS_XY[1]))
    assert space.contains_xy(LMS_XY[0] + 5.0, LMS_XY[1])  # the LD-MRS saw it free
    assert not space.contains_xy(3.1 + 10.5, 0.03)  # nobody saw beyond the wall


_WILD = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, 1e300, -1e300]))


@pytest.mark.kernel_bounds
@settings(max_examples=100, deadline=None)
@given(ends=st.lists(st.tuples(_WILD, _WILD), min_size=1, max_size=30),
       origin=st.tuples(_WILD, _WILD), heading=_WILD)
@example(ends=[(0.0, 0.0), (0.0, 0.0)], origin=(0.0, 3355494.0), heading=0.0)  # clipped a rounding error outside
def test_hand_made_clouds_with_wild_values_never_crash(ends: list, origin: tuple, heading: float) -> None:
    import dataclasses

    cfg = config()
    cloud = ScanFuser.from_config(cfg).fuse([lms([5.0, 6.0], [0.0, 10.0])], 0, None)
    xy = np.array(ends, float)
    n = len(xy)
    origins = np.array([origin, origin], float)
    wild = dataclasses.replace(
        cloud, points_xy=xy, all_points_xy=xy,
        all_points_sensor=np.zeros(n, np.int8), ray_end_xy=xy, ray_sensor=np.arange(n).astype(np.int8) - 3,
        ray_reason=np.zeros(n, np.uint8), origins_xy=origins, headings_rad=np.array([heading, heading], float),
        points_sensor=np.arange(n).astype(np.int8) % 5 - 1)  # some indices name no sensor
    space = FreeSpaceBuilder.from_config(cfg).build(wild)
    assert all(np.isfinite(fan).all() for fan in space.fans)
    assert space.grid.cells.shape == (500, 500)


def test_deferred_fans_equal_eager_ones_even_after_later_cycles() -> None:
    cfg = config(azimuth_bin_deg=0.6)
    fuser, builder = ScanFuser.from_config(cfg), FreeSpaceBuilder.from_config(cfg)
    first = fuser.fuse([lms(np.full(181, 8.0), np.linspace(-45, 45, 181))], 0, None)
    deferred = builder.build(first, grid=False, fans=False)
    assert deferred.grid is None
    builder.build(fuser.fuse([lms(np.full(181, 3.0), np.linspace(-90, 0, 181))], 0, None))  # another cycle
    eager = builder.build(first)
    assert all(np.array_equal(a, b) for a, b in zip(deferred.fans, eager.fans))
    assert deferred.polygon.equals(eager.polygon)
