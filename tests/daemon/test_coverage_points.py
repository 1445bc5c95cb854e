"""The coverage boundary's resampling: exactly GEOS's `line_interpolate_point`, which it replaces for speed."""

from __future__ import annotations

import math

import numpy as np
import shapely
from hypothesis import example, given, settings
from hypothesis import strategies as st

from daemon.runtime.coverage import points_along

coordinate = st.floats(min_value=-200.0, max_value=200.0, allow_nan=False, allow_infinity=False)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(coordinate, coordinate), min_size=2, max_size=30),
       st.floats(min_value=0.02, max_value=5.0), st.booleans())
@example([(0.0, 0.0), (0.0, 1.4428160834785692e-183), (0.0, 1.0)], 1.0, False)  # a first segment of no length
def test_points_along_is_geos_interpolation_bit_for_bit(vertices: list[tuple[float, float]], spacing: float,
                                                       repeat_a_vertex: bool) -> None:
    if repeat_a_vertex:
        vertices = vertices[:1] + vertices  # a zero-length first segment
    line = shapely.LineString(vertices)
    if line.length == 0.0:
        return
    count = min(5000, max(2, math.ceil(line.length / spacing) + 1))
    distances = np.linspace(0.0, line.length, count)
    expected = shapely.get_coordinates(shapely.line_interpolate_point(line, distances))
    got = points_along(shapely.get_coordinates(line), distances)
    assert np.array_equal(got, expected)


def test_points_along_ends_and_vertices() -> None:
    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    got = points_along(square, np.array([0.0, 1.0, 2.0, 3.0, 6.0, 7.5]))
    assert np.array_equal(got, [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 2.0], [0.0, 2.0]])
