"""The configuration a replay runs with: a file, or the one recorded in the log, and `--set` changes on top.

    config, notes = replay_config(log, "car.yaml", ["planner.hypotheses.count=41"])

`--set KEY.PATH=VALUE` takes a YAML value (`0.5`, `true`, `[1, 2]`, `{mode: fixed}`) at a dotted key path of
the file's layout (`sensors.ldmrs.enabled=false`, `freshness.lidar_s=0.2`); the result is validated like a
file, so an unknown key or a bad value is a `ConfigError` naming the key path. A recorded configuration names
the DBC where it was on the recording machine; where that file is missing here, the project's DBC of the same
name is used and a note says so.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from daemon.core.config import AppConfig, parse_config
from daemon.core.errors import ConfigError, ConfigIssue
from daemon.recording.reader import DriveLog
from daemon.replay.errors import ReplaySetupError


def apply_override(data: dict[str, Any], item: str) -> None:
    """Set `KEY.PATH=VALUE` in a configuration's mapping (ConfigError for an item of another shape)."""
    key, sep, text = item.partition("=")
    parts = key.strip().split(".")
    if not sep or not all(parts):
        raise ConfigError("--set", [ConfigIssue(key or item, f"expected KEY.PATH=VALUE (e.g. freshness.lidar_s=0.2), "
                                                            f"got {item!r}")])
    try:
        value = yaml.safe_load(text) if text.strip() else None
    except yaml.YAMLError as exc:
        raise ConfigError("--set", [ConfigIssue(key, f"the value is not YAML: {exc}")]) from None
    node = data
    for depth, part in enumerate(parts[:-1]):
        child = node.get(part)
        if child is None:
            child = node[part] = {}
        if not isinstance(child, dict):
            where = ".".join(parts[:depth + 1])
            raise ConfigError("--set", [ConfigIssue(where, f"is a value, not a section: cannot set {key}")])
        node = child
    node[parts[-1]] = value


def replay_config(log: DriveLog, path: str | None, overrides: list[str]) -> tuple[AppConfig, list[str]]:
    """The configuration (`path`, else the log's own) with `overrides` applied, and notes on what was filled in.
    ConfigError for a bad file or override; ReplaySetupError when there is no configuration at all."""
    notes: list[str] = []
    base_dir: Path | None = None
    if path is not None:
        file = Path(path)
        try:
            text = file.read_text(encoding="utf-8")
        except OSError as exc:
            raise ConfigError(str(file), [ConfigIssue("", f"cannot read the file: {exc.strerror or exc}")]) from None
        source, base_dir = str(file), file.resolve().parent
    else:
        recorded = log.config_yaml
        if recorded is None:
            raise ReplaySetupError("the drive log holds no configuration (an import without --config?): give "
                                   "--config FILE")
        text, source = recorded, "the configuration recorded in the log"
    try:
        data = yaml.safe_load(text) or {}
    except yaml.YAMLError:
        data = None
    if not isinstance(data, dict):
        return parse_config(text, source=source, base_dir=base_dir), notes  # its own, precise error
    for item in overrides:
        apply_override(data, item)
    if path is None:
        _find_dbc(data, notes)
    config = parse_config(yaml.safe_dump(data, sort_keys=False), source=source, base_dir=base_dir)
    if overrides:
        notes.append("changed: " + ", ".join(overrides))
    return config, notes


def _find_dbc(data: dict[str, Any], notes: list[str]) -> None:
    from drivers.obd2.dbc import default_dbc_path

    can = data.get("can")
    if not isinstance(can, dict) or not isinstance(can.get("dbc"), str):
        return
    recorded = Path(can["dbc"])
    if recorded.exists():
        return
    local = default_dbc_path().parent / recorded.name
    if local.exists():
        can["dbc"] = str(local)
        notes.append(f"the recorded DBC {recorded} is not here: using {local}")
