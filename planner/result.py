"""`PlanResult`: everything one planning cycle decided, as arrays, with per-hypothesis views and JSON."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner import kernels as k
from planner.attractor import AttractorPose


@dataclass(frozen=True)
class HypothesisResult:
    """One arc and its score terms (raw and normalised), as the thesis defines them."""

    index: int
    road_wheel_angle: float
    """Road-wheel steering angle, rad (positive left)."""
    curvature: float
    """1/m; 0.0 exactly when straight."""
    length_m: float
    """Length planned, m (the policy's length, clamped to half a circle)."""
    clamped: bool
    """True when the policy's length exceeded half a circle and was cut to pi R."""
    nodes: np.ndarray
    """(n, 3): x, y, heading of each node, the first at length/n."""
    fs: float
    cl: float
    dap_m: float
    adap_rad: float
    dlo_m: float
    dap_norm: float
    adap_norm: float
    dlo_norm: float
    score: float
    first_obstacle_m: float | None
    """Arc length travelled before the footprint first touches an obstacle, as this mode tests; None if never."""
    nearest_node: int
    """Index (0-based) of the node nearest the attractor: DAP and ADAP are taken there."""
    tested_poses: int
    """Poses whose footprint corners DLO used (the start pose and nodes up to `nearest_node`)."""

    def to_dict(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "road_wheel_angle_deg": math.degrees(self.road_wheel_angle),
            "curvature_per_m": self.curvature,
            "length_m": self.length_m,
            "length_clamped": self.clamped,
            "nodes": [{"x_m": float(x), "y_m": float(y), "heading_deg": math.degrees(float(h))}
                      for x, y, h in self.nodes],
            "fs": self.fs, "cl": self.cl,
            "dap_m": self.dap_m, "dap_norm": self.dap_norm,
            "adap_rad": self.adap_rad, "adap_norm": self.adap_norm,
            "dlo_m": self.dlo_m, "dlo_norm": self.dlo_norm,
            "score": self.score,
            "first_obstacle_m": self.first_obstacle_m,
            "nearest_node": self.nearest_node,
            "tested_poses": self.tested_poses,
        }


@dataclass(frozen=True, eq=False)
class PlanResult:
    """One cycle's output. Its arrays are its own (read-only): a result stays valid after later cycles."""

    mode: str
    """Collision mode used: `swept` or `thesis`."""
    speed_mps: float
    """Speed magnitude the lengths were sized for, m/s."""
    attractor: AttractorPose
    angles: np.ndarray
    """(H,) road-wheel angles, rad, in priority order."""
    curvature: np.ndarray
    """(H,) 1/m."""
    lengths_m: np.ndarray
    """(H,) lengths planned, m."""
    clamped: np.ndarray
    """(H,) True where the policy's length was cut to half a circle."""
    nodes: np.ndarray
    """(H, n, 3) x, y, heading of every node."""
    terms: np.ndarray
    """(H, planner.kernels.COLUMNS): FS, CL, DAP, ADAP, DLO, their norms, score, first obstacle, ..."""
    chosen_index: int | None
    """The winning hypothesis (highest score, first on ties); None when none is free."""
    advised_road_wheel_angle: float | None
    """Road-wheel steering to publish, rad: the smoothed mean when it is itself free, else the chosen angle."""
    smoothed: bool
    """True when `advised_road_wheel_angle` is the smoothed mean rather than the chosen angle."""
    smoothing_blocked: bool
    """True when the smoothed angle was collision-checked, found blocked, and the filter reset."""
    advised_speed_mps: float
    """Advised speed, m/s; 0 when no hypothesis is free."""
    min_dist_to_obstacles_m: float
    """The thesis's metric: min distance from the footprint corners at the current pose, capped (10 m)."""
    reason: str | None
    """Why no hypothesis is free ("no free path: ..."); None when one is."""

    @property
    def free(self) -> bool:
        return self.chosen_index is not None

    @property
    def scores(self) -> np.ndarray:
        return self.terms[:, k.SCORE]

    @property
    def fs(self) -> np.ndarray:
        return self.terms[:, k.FS]

    @property
    def first_obstacle_m(self) -> np.ndarray:
        """(H,) arc length to the first obstacle along each arc, m (inf when none)."""
        return self.terms[:, k.FIRST_OBSTACLE]

    def __len__(self) -> int:
        return int(self.angles.size)

    def hypothesis(self, index: int) -> HypothesisResult:
        row = self.terms[index]
        first = float(row[k.FIRST_OBSTACLE])
        return HypothesisResult(
            index=index, road_wheel_angle=float(self.angles[index]), curvature=float(self.curvature[index]),
            length_m=float(self.lengths_m[index]), clamped=bool(self.clamped[index]), nodes=self.nodes[index],
            fs=float(row[k.FS]), cl=float(row[k.CL]), dap_m=float(row[k.DAP]), adap_rad=float(row[k.ADAP]),
            dlo_m=float(row[k.DLO]), dap_norm=float(row[k.DAP_NORM]), adap_norm=float(row[k.ADAP_NORM]),
            dlo_norm=float(row[k.DLO_NORM]), score=float(row[k.SCORE]),
            first_obstacle_m=first if math.isfinite(first) else None,
            nearest_node=int(row[k.NEAREST_NODE]), tested_poses=int(row[k.TESTED_POSES]))

    @property
    def hypotheses(self) -> list[HypothesisResult]:
        return [self.hypothesis(i) for i in range(len(self))]

    @property
    def chosen(self) -> HypothesisResult | None:
        return None if self.chosen_index is None else self.hypothesis(self.chosen_index)

    def to_dict(self) -> dict[str, Any]:
        """The whole result as plain JSON types (angles in degrees, `_deg` keys; None for 'no value')."""
        angle = self.advised_road_wheel_angle
        return {
            "mode": self.mode,
            "speed_mps": self.speed_mps,
            "attractor": {"x_m": self.attractor.x, "y_m": self.attractor.y,
                          "heading_deg": math.degrees(self.attractor.heading)},
            "chosen_index": self.chosen_index,
            "advised_road_wheel_angle_deg": None if angle is None else math.degrees(angle),
            "smoothed": self.smoothed,
            "smoothing_blocked": self.smoothing_blocked,
            "advised_speed_mps": self.advised_speed_mps,
            "min_dist_to_obstacles_m": self.min_dist_to_obstacles_m,
            "reason": self.reason,
            "hypotheses": [h.to_dict() for h in self.hypotheses],
        }
