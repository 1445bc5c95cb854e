"""The configuration loader: the shipped files load, and bad input gets one clear error naming the key path."""

from __future__ import annotations

import math
from pathlib import Path

import pydantic
import pytest

from daemon.core.config import AppConfig, dump_config, load_config, parse_config
from daemon.core.config.docgen import missing_descriptions, render
from daemon.core.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]


def issues_of(text: str) -> list[tuple[str, str]]:
    with pytest.raises(ConfigError) as caught:
        parse_config(text)
    return [(issue.path, issue.message) for issue in caught.value.issues]


def test_real_car_config_loads_with_si_units() -> None:
    config = load_config(ROOT / "config" / "atlascar2.yaml")
    assert set(config.sensors) == {"ldmrs", "lms_left", "lms_right"}
    left = config.sensors["lms_left"]
    assert left.kind == "lms1xx" and left.effective_protocol == "cola-b" and left.effective_port == 2112
    assert left.mounting.yaw == pytest.approx(math.radians(46.5))
    assert config.vehicle.max_road_wheel_angle == pytest.approx(math.radians(41.5))
    assert config.vehicle.front_overhang_m == pytest.approx(3.17)
    assert config.can.dbc == (ROOT / "config" / "imiev.dbc")  # relative to the config file, not the cwd


def test_loopback_config_stays_on_loopback() -> None:
    config = load_config(ROOT / "config" / "loopback.yaml")
    assert all(sensor.host == "127.0.0.1" for sensor in config.sensors.values())
    assert config.can.interface == "virtual"
    assert config.zenoh.multicast_scouting is False
    assert all("127.0.0.1" in endpoint for endpoint in config.zenoh.listen + config.zenoh.connect)
    ports = [sensor.effective_port for sensor in config.sensors.values()]
    assert len(set(ports)) == len(ports)


def test_empty_file_gives_thesis_defaults() -> None:
    config = parse_config("")
    planner = config.planner
    assert len(planner.hypotheses.angles()) == 27
    assert planner.hypotheses.angles()[:3] == pytest.approx((0.0, math.radians(3), -math.radians(3)))
    assert (planner.weights.dap, planner.weights.adap, planner.weights.dlo) == (0.10, 0.00, 0.90)
    assert planner.lane_crossing_factor == 0.40 and planner.length.friction_mu == 0.393
    assert config.vehicle.wheelbase_m == 2.55


def test_explicit_steering_angles_override_step() -> None:
    config = parse_config("planner: {hypotheses: {steering_angles_deg: [0, 10, -10]}}")
    assert config.planner.hypotheses.angles() == pytest.approx((0.0, math.radians(10), -math.radians(10)))


def test_objects_are_immutable() -> None:
    config = parse_config("")
    with pytest.raises(pydantic.ValidationError):
        config.vehicle.wheelbase_m = 3.0  # type: ignore[misc]


def test_dump_round_trips_in_yaml_units() -> None:
    original = load_config(ROOT / "config" / "atlascar2.yaml")
    text = dump_config(original)
    assert "yaw_deg: 46.5" in text
    again = parse_config(text)
    assert again == original


@pytest.mark.parametrize(
    ("text", "path", "fragment"),
    [
        ("planer: {}", "planer", "did you mean 'planner'"),
        ("vehicle: {wheelbase_m: abc}", "vehicle.wheelbase_m", "valid number"),
        ("vehicle: {wheelbase_m: -2.55}", "vehicle.wheelbase_m", "greater than 0.5"),
        ("planner: {weights: {dlo: 1.5}}", "planner.weights.dlo", "less than or equal to 1"),
        ("sensors: {front: {kind: velodyne, host: 127.0.0.1}}", "sensors.front.kind", "'lms1xx' or 'ldmrs'"),
        ("sensors: {front: {kind: ldmrs}}", "sensors.front.host", "missing"),
        ("sensors: {front: {kind: ldmrs, host: 127.0.0.1, port: 70000}}", "sensors.front.port", "65535"),
        ("sensors: {front: {kind: ldmrs, host: 'not a host!'}}", "sensors.front.host", "host name"),
        ("sensors: {f: {kind: lms1xx, host: 127.0.0.1, mounting: {yaw: 45}}}", "sensors.f.mounting.yaw",
         "did you mean 'yaw_deg'"),
        ("sensors: {f: {kind: lms1xx, host: 127.0.0.1, mounting: {yaw_deg: 270}}}", "sensors.f.mounting.yaw_deg",
         "less than or equal to 180"),
        ("sensors: {f: {kind: ldmrs, host: 127.0.0.1, protocol: cola-b}}", "sensors.f", "does not fit kind"),
        ("sensors: {f: {kind: ldmrs, host: 127.0.0.1, scan_frequency_hz: 30}}", "sensors.f", "12.5, 25.0, 50.0"),
        ("planner: {collision_mode: exact}", "planner.collision_mode", "'swept' or 'thesis'"),
        ("planner: {hypotheses: {steering_angles_deg: [0, 95]}}", "planner.hypotheses.steering_angles_deg[1]",
         "89"),
        ("planner: {hypotheses: {nodes: 2.5}}", "planner.hypotheses.nodes", "integer"),
        ("planner: {length: {min_m: 30, max_m: 20}}", "planner.length", "must not exceed"),
        ("planner: {length: {policy: per_hypothesis}}", "planner.length", "one length per hypothesis"),
        ("vehicle: {length_m: 3.0, rear_overhang_m: 3.5}", "vehicle", "less than length_m"),
        ("zenoh: {listen: ['127.0.0.1:7447']}", "zenoh.listen[0]", "tcp/127.0.0.1:7447"),
        ("can: {interface: udp_multi" "cast}", "can", "multicast"),
        ("logging: {level: LOUD}", "logging.level", "'DEBUG'"),
        ("freshness: {lidar_s: 0}", "freshness.lidar_s", "greater than 0"),
        ("fusion: {grid: {cell_m: 0.2, extent: 5}}", "fusion.grid.extent", "did you mean 'half_extent_m'"),
    ],
)
def test_bad_value_names_key_path(text: str, path: str, fragment: str) -> None:
    found = issues_of(text)
    assert any(p == path and fragment in message for p, message in found), found


def test_every_error_is_reported_at_once() -> None:
    found = issues_of("planer: {}\nvehicle: {width_m: -1}\nzenoh: {mode: star}")
    assert {p for p, _ in found} == {"planer", "vehicle.width_m", "zenoh.mode"}


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("vehicle: {wheelbase_m: 2.55\n", "YAML syntax error: line"),
        ("vehicle: {}\nvehicle: {}\n", "duplicate key 'vehicle'"),
        ("- just\n- a list\n", "expected a mapping"),
        ("42", "expected a mapping"),
    ],
)
def test_document_level_errors(text: str, fragment: str) -> None:
    found = issues_of(text)
    assert len(found) == 1 and found[0][0] == "" and fragment in found[0][1], found


def test_missing_and_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="file not found"):
        load_config(tmp_path / "nope.yaml")
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(binary)


def test_error_message_lists_source_and_count(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("planer: {}\n")
    with pytest.raises(ConfigError) as caught:
        load_config(bad)
    text = str(caught.value)
    assert str(bad) in text and "1 configuration error" in text and "planer: unknown key" in text


def test_every_key_is_documented() -> None:
    assert missing_descriptions() == []


def test_configuration_reference_is_current() -> None:
    committed = (ROOT / "docs" / "configuration.md").read_text()
    assert committed == render(), "docs/configuration.md is stale: run `make docs`"


def test_schema_root_is_app_config() -> None:
    assert isinstance(parse_config("{}"), AppConfig)
