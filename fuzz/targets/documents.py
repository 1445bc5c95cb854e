"""Files a person writes or a tool exports: configuration YAML, scene JSON (through `plan`), capture files
(through `decode`, with format and protocol detection)."""

from __future__ import annotations

import contextlib
import io
import json
import tempfile
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from daemon.cli import main
from daemon.core.config import AppConfig, dump_config, load_config, parse_config
from daemon.core.errors import ConfigError
from fuzz import seeds
from fuzz.registry import expect, target
from planner.arc_planner import ArcPlanner
from planner.errors import SceneError
from planner.freespace import FreeSpaceBuilder
from planner.scene import parse_scene

# Everything a target runs is imported here, at the top: atheris instruments only what is imported inside its
# import hook (fuzz.worker), so a module imported inside a target function would run without coverage.

MAX_LEN = 16 * 1024
_TMP = Path(tempfile.mkdtemp(prefix="atlascar2-fuzz-doc-"))
YAML_TOKENS = (b": ", b"\n  ", b"- ", b"[", b"]", b"{", b"}", b"&a ", b"*a", b"<<: *a", b"? ", b"!!int ", b"!!float ",
               b"!!timestamp ", b"!!binary ", b".nan", b".inf", b"1e400", b"0x", b"99999999999999999999999", b"'",
               b'"', b"|", b">", b"---", b"...", b"%YAML 1.1", b"planner:", b"hypotheses:", b"steering_step_deg: ",
               b"sensors:", b"kind: ldmrs", b"host: 127.0.0.1", b"grid:", b"cell_m: ", b"_deg: ")


@target("config-yaml", seeds=lambda: seeds.configs(MAX_LEN), max_len=MAX_LEN, dictionary=YAML_TOKENS)
def config_yaml(data: bytes) -> int:
    """Configuration files: YAML limits, schema and derived-size checks; what loads must dump and load again."""
    path = _TMP / "config.yaml"
    path.write_bytes(data)
    try:
        config = load_config(path)
    except ConfigError:
        return 1
    again = parse_config(dump_config(config), base_dir=path.parent)
    expect(again == config, "a configuration does not load again from its own dump")
    build_sized_by(config)
    return 0


def build_sized_by(config: AppConfig) -> None:
    """What a valid configuration sizes: the planner's buffers (hypotheses x nodes) and the occupancy grid. A
    configuration that validates must keep them within memory (the memory oracle watches)."""
    ArcPlanner(config.planner, config.vehicle, warm_up=False)
    grid = FreeSpaceBuilder.from_config(config)
    np.zeros((grid.rows, grid.cols), dtype=np.int8)


@cache
def _planner(mode: str) -> Any:
    config = AppConfig()
    return ArcPlanner(config.planner, config.vehicle, mode=mode)


@target("scene-plan", seeds=lambda: seeds.scenes(MAX_LEN), numba=True, max_len=MAX_LEN,
        dictionary=(b'"obstacles": ', b'"speed_mps": ', b'"attractor": ', b'"x_m": ', b'"heading_deg": ',
                    b'"route": ', b'"previous": ', b'"next": ', b'"lane_lines": ', b"1e308", b"NaN", b"-0", b"[[",
                    b"]]", b"99999999999999999999999"))
def scene_plan(data: bytes) -> int:
    """Scene files through `plan`: JSON limits, the scene checks, one planning cycle, the printed result."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        return 1  # load_scene's typed error for such a file
    try:
        scene = parse_scene(text)
    except SceneError:
        return 1
    for mode in ("swept", "thesis"):
        result = _planner(mode).plan(scene.obstacles, scene.speed_mps, attractor=scene.attractor, route=scene.route,
                                     lane_lines=scene.lane_lines)
        json.dumps(result.to_dict(), allow_nan=False)
    return 0


@target("capture-wireshark-json", seeds=lambda: seeds.wireshark_json(MAX_LEN), numba=True, max_len=MAX_LEN,
        dictionary=(b'"_source"', b'"layers"', b'"tcp"', b'"tcp.payload"', b'"Timestamps"', b'"tcp.time_relative"',
                    b"02:02:02:02", b"73:53:4e", b"[", b"{", b"NaN", b"1e999"))
def capture_wireshark_json(data: bytes) -> int:
    """Wireshark JSON exports through `decode` (read packet by packet, then the CoLa-B decoder)."""
    return decode_file(data, "capture.json", "wireshark-json")


@target("capture-auto", seeds=lambda: seeds.cola_streams("cola-a", 4096)[:4] + seeds.ldmrs_streams(8192)[:4]
        + [b"sSN LMDscandata 1 1\n", b"AFFEC0C2 0000\n", b"02:02:02:02:00\n"], numba=True, max_len=MAX_LEN,
        dictionary=(b"\x02s", b"\x02\x02\x02\x02", b"\xaf\xfe\xc0\xc2", b"AFFEC0C2", b"02:02:02:02", b"sSN ", b"\n",
                    b"[", b"{"))
def capture_auto(data: bytes) -> int:
    """Capture files of any format through `decode` with format and protocol detection, as a user runs it."""
    return decode_file(data, "capture", "auto")


def decode_file(data: bytes, name: str, fmt: str) -> int:
    """`atlascar2 decode FILE --input FMT` with its output discarded; exit 0, 1 or 2, never a traceback."""
    path = _TMP / name
    path.write_bytes(data)
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        code = main(["decode", str(path), "--input", fmt])
    expect(code in (0, 1, 2), f"decode exited {code}")
    return int(code != 0)
