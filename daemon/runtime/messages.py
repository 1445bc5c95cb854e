"""The daemon's Zenoh API: every payload type, defined once (msgspec), JSON on the wire.

Each message carries `version` (`API_VERSION`, raised on any incompatible change), `stamp_ns` (the host's
monotonic clock: the planning instant, comparable with the daemon's other stamps and, on one machine,
with another process's CLOCK_MONOTONIC) and `wall_ns` (UTC, for people and logs). SI units and the
project's conventions (docs/conventions.md), except angles, which are degrees in keys that end in `_deg`.

`KEYS` lists every key under the configured prefix with its type; `docs/zenoh-api/` holds the JSON Schemas
generated from these types (`python -m daemon.runtime.messages docs/zenoh-api`; a test fails when they are
stale) and docs/zenoh-api.md explains them.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec

API_VERSION = 1
Level = Literal["info", "caution", "warning", "critical"]
LEVELS: tuple[Level, ...] = ("info", "caution", "warning", "critical")


def _doc(text: str) -> msgspec.Meta:
    return msgspec.Meta(description=text)


class Message(msgspec.Struct, frozen=True, kw_only=True):
    version: Annotated[int, _doc("API version of this payload (docs/zenoh-api.md)")] = API_VERSION
    stamp_ns: Annotated[int, _doc("host monotonic time (CLOCK_MONOTONIC) of the cycle or snapshot, ns")]
    wall_ns: Annotated[int, _doc("UTC time of the same instant, ns since the Unix epoch")]


class Decision(Message, frozen=True, kw_only=True):
    """The planner's advice for one cycle, made only from inputs inside their freshness limits."""

    seq: Annotated[int, _doc("cycle number since the daemon started (decisions and holds)")]
    status: Annotated[Literal["full", "degraded"], _doc(
        "`degraded`: some lidar was stale and what only it covered counted as blocked")]
    sensors_used: list[str]
    sensors_left_out: Annotated[dict[str, float | None], _doc(
        "stale or silent sensors: age of their newest scan, s (null: none yet)")]
    steering_road_wheel_deg: Annotated[float | None, _doc(
        "advised ROAD-wheel angle, degrees, positive left; null: no free path (stop)")]
    advised_speed_mps: float
    free_path: bool
    chosen_index: int | None
    min_dist_to_obstacles_m: Annotated[float, _doc(
        "the thesis's clearance: least distance from the footprint corners at the current pose, capped")]
    vehicle_speed_mps: float
    road_wheel_deg: Annotated[float | None, _doc("the car's measured road-wheel angle, degrees (null: stale)")]
    trigger: Annotated[str, _doc("sensor whose scan started the cycle, or `timer`")]
    trigger_recv_ns: Annotated[int | None, _doc("host monotonic receive time of that scan's last byte, ns")]
    ages_s: Annotated[dict[str, float | None], _doc("planning time minus each sensor's newest sweep, s")]
    compute_ms: Annotated[float, _doc("the cycle's own compute time (fusion, coverage, planning, checks), ms")]


class MinDist(Message, frozen=True, kw_only=True):
    """The thesis's `min_dist_to_obstacles` of each decision, on its own key for plotting."""

    seq: int
    min_dist_to_obstacles_m: float


class AssistWarning(Message, frozen=True, kw_only=True):
    """One driver-assist warning: what, how serious, the figures behind it and one human sentence."""

    code: Annotated[str, _doc("forward_collision, steer_advice, no_free_path, lane_crossing, sensor_degraded, "
                              "vehicle_data_degraded, no_decision")]
    level: Level
    text: str
    figures: dict[str, float | str | bool | None]
    since_ns: Annotated[int, _doc("host monotonic time it was raised, ns")]


class WarningChange(msgspec.Struct, frozen=True, kw_only=True):
    code: str
    change: Literal["raised", "cleared", "level"]
    level: Level | None


class Warnings(Message, frozen=True, kw_only=True):
    """Every active warning; published on every change and at `assist.repeat_s` while any is active."""

    active: list[AssistWarning]
    changes: Annotated[list[WarningChange], _doc("what changed since the previous message (empty: a repeat)")]


class VehicleReading(msgspec.Struct, frozen=True, kw_only=True):
    value: float | str | None
    source: str | None
    age_s: float | None
    reason: str | None


class VehicleReport(Message, frozen=True, kw_only=True):
    """The car's motion as the daemon reads it from CAN, freshness applied."""

    speed_mps: VehicleReading
    steering_wheel_deg: VehicleReading
    road_wheel_deg: VehicleReading
    gear: VehicleReading


class Component(msgspec.Struct, frozen=True, kw_only=True):
    kind: Literal["lidar", "can", "planner", "publisher", "recorder"]
    state: Annotated[str, _doc("lidar: connecting, configuring, streaming, stale, error, stopped; "
                               "can: ok, stale, error; planner: starting, full, degraded, no_decision, error; "
                               "recorder (with `run --record`): recording, stopped, failed")]
    reason: str
    rate_hz: Annotated[float, _doc("scans, frames or cycles per second over the last second")]
    age_s: Annotated[float | None, _doc("since the newest scan, frame or cycle, s")]
    drops: Annotated[int, _doc("inputs lost: scans overwritten before a cycle used them, bad telegrams or "
                               "frames")]
    reconnects: int
    device: Annotated[dict[str, str], _doc("what the device says it is (serial, firmware), where it says")]


class Health(Message, frozen=True, kw_only=True):
    """Per component; published at `daemon.health_hz` and on every state change."""

    state: Literal["starting", "ok", "degraded", "no_decision"]
    components: dict[str, Component]


class Hypotheses(Message, frozen=True, kw_only=True):
    """Every hypothesis of the newest decision, as parallel arrays; at the dashboard rate."""

    seq: int
    mode: str
    chosen_index: int | None
    road_wheel_deg: list[float]
    length_m: list[float]
    score: list[float]
    free: list[bool]
    first_obstacle_m: Annotated[list[float | None], _doc("null: nothing met along the arc")]


class Obstacles(Message, frozen=True, kw_only=True):
    """The fused obstacle cloud of the newest cycle (vehicle frame at its planning time); dashboard rate."""

    seq: int
    sensors: list[str]
    xy_cm: Annotated[list[int], _doc("x0, y0, x1, y1, ... in centimetres, vehicle frame")]
    sensor_index: Annotated[list[int], _doc("per point, its sensor's index in `sensors`")]


class FreeSpaceView(Message, frozen=True, kw_only=True):
    """The merged free-space polygon and the occupancy grid of the newest cycle; dashboard rate."""

    seq: int
    rings_cm: Annotated[list[list[int]], _doc("exterior rings, each x0, y0, x1, y1, ... in centimetres")]
    grid_cell_m: float
    grid_origin_xy: Annotated[list[float], _doc("corner of cell (0, 0), vehicle frame, m")]
    grid_cols: int
    grid_rows: int
    grid_cells_zlib_b64: Annotated[str, _doc(
        "row-major int8 cells (-1 unknown, 0 free, 100 occupied), zlib-compressed, base64")]


class Status(Message, frozen=True, kw_only=True):
    """Queryable `status`: what the daemon is doing right now."""

    state: str
    uptime_s: float
    ready: bool
    trigger: str | None
    cycles: int
    decisions: int
    degraded_decisions: int
    holds: int
    cycle_errors: int
    last_cycle_age_s: float | None
    compute_ms_p50: float | None
    compute_ms_p99: float | None
    overwritten: dict[str, int]
    keys: list[str]


class EffectiveConfig(Message, frozen=True, kw_only=True):
    """Queryable `config`: the effective configuration (every default filled in, YAML units)."""

    config: dict[str, Any]


KEYS: dict[str, type[Message]] = {
    "decision": Decision, "min_dist_to_obstacles": MinDist, "warnings": Warnings, "vehicle": VehicleReport,
    "health": Health, "hypotheses": Hypotheses, "obstacles": Obstacles, "freespace": FreeSpaceView,
    "status": Status, "config": EffectiveConfig,
}
"""Key (after the prefix) -> payload type. `status` and `config` are answered to queries only."""
QUERY_ONLY = ("status", "config")
LIVELINESS_KEY = "alive"

_encoder = msgspec.json.Encoder()


def encode(message: Message) -> bytes:
    return _encoder.encode(message)


def decode(key: str, payload: bytes) -> Message:
    """The message on `key` (after the prefix); msgspec.ValidationError / DecodeError when it is not one."""
    return msgspec.json.decode(payload, type=KEYS[key])


def schemas() -> dict[str, dict[str, Any]]:
    """JSON Schema of every key's payload."""
    return {key: msgspec.json.schema(cls) for key, cls in KEYS.items()}


def write_schemas(directory: Path) -> list[Path]:
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for key, schema in schemas().items():
        path = directory / f"{key}.schema.json"
        path.write_bytes(msgspec.json.format(msgspec.json.encode(schema), indent=2) + b"\n")
        written.append(path)
    return written


if __name__ == "__main__":
    for path in write_schemas(Path(sys.argv[1] if len(sys.argv) > 1 else "docs/zenoh-api")):
        print(path)
