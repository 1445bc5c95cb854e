"""Scene files for `atlascar2 plan`: one planning cycle's inputs as JSON (format: docs/scene-format.md).

A scene is read within the input limits (docs/limits.md): file size, JSON nesting, integer length, point
count, and every number finite and within the range a scene can mean (coordinates within 10 km of the car,
speeds up to 100 m/s), so that no scene file can make `plan` overflow, run for minutes or print a traceback.
"""

from __future__ import annotations

import json
import math
import reprlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from daemon.core.limits import MAX_SCENE_BYTES, MAX_SCENE_POINTS, LimitError, check_file_size, load_json
from planner.attractor import AttractorPose
from planner.errors import SceneError

_KEYS = {"obstacles", "speed_mps", "attractor", "route", "lane_lines", "description"}
MAX_COORDINATE_M = 10_000.0
"""Largest |x| or |y| of a scene point, m: far beyond any sensor, and far from overflowing a squared distance."""
MAX_SPEED_MPS = 100.0
"""Largest |speed_mps| of a scene."""


@dataclass(frozen=True, eq=False)
class Scene:
    obstacles: np.ndarray
    """(N, 2) obstacle points in the vehicle frame, m."""
    speed_mps: float
    attractor: AttractorPose | None = None
    route: tuple[tuple[float, float], tuple[float, float]] | None = None
    lane_lines: tuple[np.ndarray, ...] = field(default_factory=tuple)
    description: str = ""


def load_scene(path: str | Path) -> Scene:
    try:
        check_file_size(Path(path), MAX_SCENE_BYTES, "the scene file")
        text = Path(path).read_text(encoding="utf-8")
    except LimitError as exc:
        raise SceneError(f"{path}: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SceneError(f"{path}: cannot read: {exc}") from None
    return parse_scene(text, source=str(path))


def parse_scene(text: str, source: str = "<scene>") -> Scene:
    if len(text) > MAX_SCENE_BYTES:
        raise SceneError(f"{source}: {len(text):,} characters, more than the {MAX_SCENE_BYTES:,} a scene may have")
    try:
        data = load_json(text, "the scene")
    except LimitError as exc:
        raise SceneError(f"{source}: {exc}") from None
    except json.JSONDecodeError as exc:
        raise SceneError(f"{source}: not JSON: {exc}") from None
    if not isinstance(data, dict):
        raise SceneError(f"{source}: expected a JSON object at the top level, got {type(data).__name__}")
    unknown = [key for key in data if key not in _KEYS]
    if unknown:
        listed = ", ".join(_brief(key) for key in unknown[:5]) + (f" and {len(unknown) - 5:,} more" if len(unknown) > 5
                                                                  else "")
        raise SceneError(f"{source}: unknown key(s) {listed}; expected some of {', '.join(sorted(_KEYS))}")
    if "obstacles" not in data or "speed_mps" not in data:
        raise SceneError(f"{source}: 'obstacles' and 'speed_mps' are required")
    obstacles = _points(data["obstacles"], f"{source}: obstacles", minimum=0)
    speed = _number(data["speed_mps"], f"{source}: speed_mps", MAX_SPEED_MPS)
    attractor = route = None
    if data.get("attractor") is not None:
        attractor = _attractor(data["attractor"], f"{source}: attractor")
    if data.get("route") is not None:
        route = _route(data["route"], f"{source}: route")
    lines = data.get("lane_lines") or []
    if not isinstance(lines, list):
        raise SceneError(f"{source}: lane_lines must be a list of polylines")
    if len(lines) > MAX_SCENE_POINTS:
        raise SceneError(f"{source}: lane_lines: {len(lines):,} lines, more than the {MAX_SCENE_POINTS:,} accepted")
    lane_lines = tuple(_points(line, f"{source}: lane_lines[{i}]", minimum=2) for i, line in enumerate(lines))
    vertices = len(obstacles) + sum(len(line) for line in lane_lines)
    if vertices > MAX_SCENE_POINTS:
        raise SceneError(f"{source}: {vertices:,} points in obstacles and lane lines, more than the "
                         f"{MAX_SCENE_POINTS:,} accepted")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise SceneError(f"{source}: description must be a string")
    return Scene(obstacles, speed, attractor, route, lane_lines, description)


def _number(value: Any, where: str, limit: float = MAX_COORDINATE_M) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise SceneError(f"{where}: expected a finite number, got {_brief(value)}")
    if not -limit <= value <= limit:
        raise SceneError(f"{where}: {value:g} is beyond the +-{limit:g} a scene accepts")
    return float(value)


_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxlist, _REPR.maxdict, _REPR.maxstring, _REPR.maxlong = 2, 4, 4, 30, 24


def _brief(value: Any) -> str:
    """A short repr that never builds the whole of a large value."""
    return _REPR.repr(value)


def _points(value: Any, where: str, minimum: int) -> np.ndarray:
    if not isinstance(value, list):
        raise SceneError(f"{where}: expected a list of [x, y] pairs")
    if len(value) > MAX_SCENE_POINTS:
        raise SceneError(f"{where}: {len(value):,} points, more than the {MAX_SCENE_POINTS:,} accepted")
    rows = []
    for i, item in enumerate(value):
        if not isinstance(item, list) or len(item) != 2:
            raise SceneError(f"{where}[{i}]: expected [x, y], got {_brief(item)}")
        rows.append((_number(item[0], f"{where}[{i}][0]"), _number(item[1], f"{where}[{i}][1]")))
    if len(rows) < minimum:
        raise SceneError(f"{where}: needs at least {minimum} points, got {len(rows)}")
    return np.array(rows, dtype=np.float64).reshape(-1, 2)


def _attractor(value: Any, where: str) -> AttractorPose:
    if not isinstance(value, dict) or not {"x_m", "y_m"} <= set(value) or set(value) - {"x_m", "y_m", "heading_deg"}:
        raise SceneError(f"{where}: expected {{\"x_m\": .., \"y_m\": .., \"heading_deg\": ..}} (heading optional)")
    heading = math.radians(_number(value.get("heading_deg", 0.0), f"{where}.heading_deg", 360.0))
    return AttractorPose(_number(value["x_m"], f"{where}.x_m"), _number(value["y_m"], f"{where}.y_m"), heading)


def _route(value: Any, where: str) -> tuple[tuple[float, float], tuple[float, float]]:
    if not isinstance(value, dict) or set(value) != {"previous", "next"}:
        raise SceneError(f"{where}: expected {{\"previous\": [x, y], \"next\": [x, y]}}")
    previous = _points([value["previous"]], f"{where}.previous", minimum=1)[0]
    following = _points([value["next"]], f"{where}.next", minimum=1)[0]
    return (float(previous[0]), float(previous[1])), (float(following[0]), float(following[1]))
