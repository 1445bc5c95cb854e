"""Defect classes the fuzz campaign found in the loaders and command lines (issue 11), each as a test that
would have caught it: tracebacks instead of typed errors, inputs that never finish, whole files in memory,
CAN logs with impossible times. The limits are in daemon/core/limits.py and docs/limits.md."""

from __future__ import annotations

import contextlib
import json
import tracemalloc
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from daemon.cli import main
from daemon.core.config import parse_config
from daemon.core.config.schema import MAX_GRID_CELLS, MAX_HYPOTHESES
from daemon.core.errors import ConfigError
from daemon.core.limits import MAX_CONFIG_BYTES, MAX_NESTING, MAX_YAML_NODES, json_nesting
from drivers.sick.capture import CaptureError, read_capture_chunks
from planner.errors import SceneError
from planner.scene import load_scene, parse_scene

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def config_error(text: str) -> str:
    with pytest.raises(ConfigError) as caught:
        parse_config(text)
    return str(caught.value)


def peak_bytes(fn) -> int:  # type: ignore[no-untyped-def]
    tracemalloc.start()
    try:
        fn()
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    return peak


# ------------------------------------------------------------------------------------- configuration
@pytest.mark.parametrize("key", ["[a, b]", "{a: 1}"])
def test_a_key_that_is_a_list_or_a_map_is_a_config_error(key: str) -> None:
    assert "every key is a string" in config_error(f"? {key}\n: 1\n")


@pytest.mark.parametrize("text", ["a: " + "[" * 1000 + "]" * 1000, "".join(" " * i + f"k{i}:\n" for i in range(200)),
                                  "a: " + "{b: " * 100 + "1" + "}" * 100])
def test_nesting_1000_deep_is_a_config_error_not_a_recursion_error(text: str) -> None:
    assert "nest" in config_error(text)


@pytest.mark.parametrize("digits", [25, 400, 5000])
def test_a_long_integer_is_refused_with_its_line(digits: int) -> None:
    message = config_error("planner:\n  hypotheses:\n    nodes: " + "9" * digits + "\n")
    assert "line 3" in message and "integer" in message


def test_an_alias_bomb_is_refused_before_anything_is_built() -> None:
    bomb = "a: &a [1,1,1,1,1,1,1,1,1]\n" + "".join(
        f"{chr(98 + i)}: &{chr(98 + i)} [{', '.join([f'*{chr(97 + i)}'] * 9)}]\n" for i in range(7)) + \
        "planner:\n  hypotheses:\n    steering_angles_deg: *h\n"  # 9**8 values where the schema reads a list
    assert len(bomb) < 500
    def load() -> None:
        with pytest.raises(ConfigError):
            parse_config(bomb)

    peak = peak_bytes(load)
    assert peak < 5_000_000  # before: validated item by item and each bad item's repr built (3 s, 68 MB)
    assert f"more than {MAX_YAML_NODES:,} values" in config_error(bomb)


def test_a_file_over_the_size_limit_is_refused_unread(tmp_path: Path) -> None:
    path = tmp_path / "big.yaml"
    path.write_text("# padding\n" * (MAX_CONFIG_BYTES // 10 + 1))
    from daemon.core.config import load_config

    with pytest.raises(ConfigError, match="bytes, more than"):
        load_config(path)


def test_very_many_keys_give_a_bounded_report() -> None:
    text = "".join(f"k{i}: {i}\n" for i in range(MAX_YAML_NODES // 4))
    error = config_error(text)
    assert error.count("\n") <= 52 and "more errors" in error


@pytest.mark.parametrize(("text", "key"), [
    ("planner:\n  hypotheses:\n    steering_step_deg: 0.000001\n", "steering_step_deg"),
    ("planner:\n  hypotheses:\n    steering_angles_deg: [" + ", ".join(["1"] * (MAX_HYPOTHESES + 1)) + "]\n",
     "steering_angles_deg"),
    ("planner:\n  hypotheses:\n    steering_step_deg: 0.1\n    nodes: 200\n", "nodes"),
    ("fusion:\n  grid:\n    cell_m: 0.011\n    half_extent_m: 500\n", "cell_m"),
    ("fusion:\n  azimuth_bin_deg: 0.000001\n", "azimuth_bin_deg"),
])
def test_a_valid_looking_config_whose_derived_size_is_unbounded_is_refused(text: str, key: str) -> None:
    message = config_error(text)
    assert key in message, message


def test_the_derived_size_limits_admit_the_real_configurations() -> None:
    root = Path(__file__).resolve().parents[2]
    from daemon.core.config import load_config

    for name in ("atlascar2.yaml", "loopback.yaml"):
        config = load_config(root / "config" / name)
        side = 2 * config.fusion.grid.half_extent_m / config.fusion.grid.cell_m
        assert config.planner.hypotheses.count() <= MAX_HYPOTHESES and side * side <= MAX_GRID_CELLS


@pytest.mark.parametrize("value", [".nan", ".inf", "-.inf", "1e400"])
def test_numbers_must_be_finite(value: str) -> None:
    assert "finite" in config_error(f"vehicle:\n  wheelbase_m: {value}\n")


YAML_TOKENS = st.sampled_from(["a", "b:", " ", "\n", "  ", "- ", "[", "]", "{", "}", ",", "&x ", "*x", "? ", ": ",
                               "!!int ", "!!float ", "!!timestamp ", "!!binary ", "'", '"', "9" * 30, "1e999", "#",
                               "planner:", "hypotheses:", "nodes:", "steering_step_deg:", "0.0000001", "|", ">"])


@SETTINGS
@given(st.lists(YAML_TOKENS, max_size=60).map("".join))
def test_any_yaml_like_text_gives_a_config_or_a_config_error(text: str) -> None:
    with contextlib.suppress(ConfigError):
        parse_config(text)


# --------------------------------------------------------------------------------------------- scenes
@pytest.mark.parametrize(("text", "match"), [
    ('{"obstacles": ' + "[" * 1000 + "]" * 1000 + ', "speed_mps": 1}', "nested 1001 levels"),
    ('{"obstacles": [], "speed_mps": ' + "9" * 400 + "}", "400 digits"),
    ('{"obstacles": [], "speed_mps": ' + "9" * 5000 + "}", "5000 digits"),
    ('{"obstacles": [], "speed_mps": 1, "attractor": {"x_m": 1e308, "y_m": 0}}', "attractor.x_m"),
    ('{"obstacles": [[NaN, 0]], "speed_mps": 1}', "NaN"),
    ('{"obstacles": [[1e400, 0]], "speed_mps": 1}', "finite"),
    (json.dumps({"obstacles": [[1.0, 2.0]] * 200_001, "speed_mps": 1}), "200,001 points"),
    (json.dumps({f"k{i}": 1 for i in range(10_000)}), "and 9,995 more"),
])
def test_bad_scenes_are_scene_errors(text: str, match: str) -> None:
    with pytest.raises(SceneError, match=match):
        parse_scene(text)


def test_a_scene_file_over_the_size_limit_is_refused_unread(tmp_path: Path) -> None:
    path = tmp_path / "big.json"
    path.write_bytes(b" " * (8 * 1024 * 1024 + 1))
    with pytest.raises(SceneError, match="larger than"):
        load_scene(path)


def test_plan_with_an_attractor_at_1e308_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "scene.json"
    path.write_text('{"obstacles": [[5, 0]], "speed_mps": 2, "attractor": {"x_m": 1e308, "y_m": 0}}')
    assert main(["plan", str(path)]) == 2
    assert "attractor.x_m" in capsys.readouterr().err


JSON_VALUES = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
                           lambda inner: st.lists(inner, max_size=4) | st.dictionaries(
                               st.sampled_from(["obstacles", "speed_mps", "attractor", "x_m", "y_m", "heading_deg",
                                                "route", "previous", "next", "lane_lines", "description"]),
                               inner, max_size=5), max_leaves=30)


@SETTINGS
@given(JSON_VALUES)
def test_any_json_value_gives_a_scene_or_a_scene_error(value: object) -> None:
    with contextlib.suppress(SceneError):
        parse_scene(json.dumps(value))


def test_json_nesting_skips_brackets_inside_strings() -> None:
    assert json_nesting('{"a": "[[[[", "b": [[1]]}') == (3, 1)
    assert json_nesting('"\\"[[" ') == (0, 1)
    assert json_nesting("[\n[\n[]]]")[0] == 3 and MAX_NESTING == 32


# ------------------------------------------------------------------------------------------ captures
def wireshark(tmp_path: Path, packets: list[object] | str) -> Path:
    path = tmp_path / "capture.json"
    path.write_text(packets if isinstance(packets, str) else json.dumps(packets))
    return path


def tcp_packet(payload: str, time: object = "0.5") -> dict[str, object]:
    return {"_source": {"layers": {"tcp": {"tcp.payload": payload, "Timestamps": {"tcp.time_relative": time}}}}}


@pytest.mark.parametrize(("packets", "match"), [
    ([tcp_packet("02:73", time=[1, 2])], "time_relative is a list"),
    ([tcp_packet("02:73", time="nan")], "not a finite time"),
    ("[" + "[" * 2000 + "]" * 2000 + "]", "nested too deep"),
    ([tcp_packet("zz")], "not colon-separated hex"),
    ([{"_source": {"layers": {"tcp": {"tcp.payload": [1]}}}}], "tcp.payload is a list"),
    ('[{"x": ' + "1" * 50 + "}]", "digits"),
    ("[{}, ", "ends before its list does"),
    ('{"not": "a list"}', "list of packets"),
])
def test_bad_wireshark_exports_are_capture_errors(tmp_path: Path, packets: list[object] | str, match: str) -> None:
    with pytest.raises(CaptureError, match=match):
        list(read_capture_chunks(wireshark(tmp_path, packets), "wireshark-json"))


def test_a_wireshark_export_is_read_packet_by_packet(tmp_path: Path) -> None:
    payload = ":".join(["02"] * 4 + ["aa"] * 4000)
    path = tmp_path / "capture.json"
    with path.open("w") as f:
        f.write("[")
        for i in range(1500):  # about 18 MB
            f.write(("," if i else "") + json.dumps(tcp_packet(payload, time=str(i / 50))))
        f.write("]")
    count = 0

    def read() -> None:
        nonlocal count
        for _, _chunk in read_capture_chunks(path, "wireshark-json"):
            count += 1

    assert peak_bytes(read) < 2_000_000 and count == 1500


@pytest.mark.parametrize("fmt", ["raw", "hex", "text"])
def test_other_capture_formats_are_streamed_even_one_huge_line(tmp_path: Path, fmt: str) -> None:
    path = tmp_path / "capture"
    line = {"raw": b"\xaf" * 8_000_000, "hex": b"af" * 4_000_000, "text": b"sSN " + b"A" * 8_000_000}[fmt]
    path.write_bytes(line + b"\n")
    total = 0

    def read() -> None:
        nonlocal total
        for _, chunk in read_capture_chunks(path, fmt):
            total += len(chunk)

    assert peak_bytes(read) < 1_000_000
    assert total == {"raw": 8_000_001, "hex": 4_000_000, "text": 8_000_006}[fmt]


def test_a_hex_line_split_at_an_odd_digit_across_reads_is_still_hex(tmp_path: Path) -> None:
    digits = "a" + "bc" * 70_000 + "d"  # 140,002 digits; the separator puts the first read's end on an odd digit
    path = tmp_path / "capture.hex"
    path.write_bytes(b":" + digits.encode() + b"\n0102\n")
    assert b"".join(chunk for _, chunk in read_capture_chunks(path, "hex")) == bytes.fromhex(digits + "0102")
    path.write_bytes(b"abc\n")
    with pytest.raises(CaptureError, match="odd number"):
        list(read_capture_chunks(path, "hex"))


def test_decode_streams_a_large_capture(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from drivers.sick.lms.framing import frame
    from drivers.sick.lms.scan import make_scan_telegram
    from drivers.sick.lms.telegrams import encode_payload

    telegram = frame(encode_payload(make_scan_telegram([5.0] * 541), "cola-b"), "cola-b")
    path = tmp_path / "big.bin"
    path.write_bytes(telegram * 10)
    assert main(["decode", str(path), "--summary-only"]) == 0  # imports and kernels loaded: not counted below
    capsys.readouterr()
    path.write_bytes(telegram * (24_000_000 // len(telegram)))
    codes: list[int] = []
    peak = peak_bytes(lambda: codes.append(main(["decode", str(path), "--summary-only"])))
    summary = json.loads(capsys.readouterr().out.splitlines()[-1])["summary"]
    assert codes == [0] and summary["telegrams"] == 24_000_000 // len(telegram) and summary["errors"] == 0
    assert peak < 8_000_000, f"{peak:,} bytes for a 24 MB capture"


@pytest.mark.parametrize(("flag", "value"), [("--min-range", "nan"), ("--max-range", "inf"),
                                             ("--max-range", "1e300"), ("--min-range", "-1")])
def test_decode_range_flags_must_be_finite_metres(tmp_path: Path, capsys: pytest.CaptureFixture[str], flag: str,
                                                  value: str) -> None:
    path = tmp_path / "x.bin"
    path.write_bytes(b"\xaf\xfe\xc0\xc2")
    with pytest.raises(SystemExit) as caught:
        main(["decode", str(path), flag, value])
    assert caught.value.code == 2 and f"argument {flag}: expected a finite number" in capsys.readouterr().err


def test_range_limits_never_reach_the_kernel_unchecked() -> None:
    from drivers.sick.ldmrs.scan import range_limits_cm

    for bad in (float("nan"), float("inf"), 1e300, -1.0):
        with pytest.raises(ValueError, match="finite metres"):
            range_limits_cm(0.5, bad)


# ---------------------------------------------------------------------------------------------- CAN logs
def candump(tmp_path: Path, stamps: list[str]) -> Path:
    path = tmp_path / "drive.log"
    path.write_text("".join(f"({stamp}) can0 236#0000000000000000\n" for stamp in stamps))
    return path


@pytest.mark.parametrize("stamp", ["nan", "inf", "-inf", "1e300"])
def test_impossible_timestamps_are_counted_not_raised(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                      stamp: str) -> None:
    path = candump(tmp_path, ["1000.000", stamp, "1000.010"])
    assert main(["can-dump", "--log", str(path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.splitlines()[-1])["summary"]
    assert summary["frames"] == 2 and summary["bad_timestamps"] == 1


def test_a_jump_in_log_time_prints_one_note_not_a_line_per_interval(tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    path = candump(tmp_path, ["1000.000", "1000.200", f"{1000.2 + 1e8:.3f}", f"{1000.3 + 1e8:.3f}"])
    assert main(["can-dump", "--log", str(path), "--json", "--every", "0.1"]) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    gaps = [line["gap"] for line in lines if "gap" in line]
    assert len(lines) < 12 and len(gaps) == 1 and gaps[0]["to_t_s"] > 1e8 - 1
