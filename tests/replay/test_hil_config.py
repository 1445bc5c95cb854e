"""The configuration a replay runs with: the given file or the one recorded in the log, `--set` changes on
top, validated like a file (errors name the key path); and the command says why it cannot start (exit 2)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from replaykit import lms_config, write_synthetic_log

from daemon.core.config.loader import dump_config
from daemon.core.errors import ConfigError
from daemon.recording.reader import DriveLog
from daemon.replay.config import apply_override, replay_config
from daemon.replay.errors import ReplaySetupError
from daemon.replay.hil import HilOptions, run_hil_command


def test_set_takes_yaml_values_at_dotted_key_paths() -> None:
    data: dict[str, Any] = {"freshness": {"lidar_s": 0.5}}
    apply_override(data, "freshness.lidar_s=0.2")
    apply_override(data, "planner.attractor={mode: fixed, x_m: 6}")
    apply_override(data, "sensors.ldmrs.enabled=false")
    assert data == {"freshness": {"lidar_s": 0.2}, "planner": {"attractor": {"mode": "fixed", "x_m": 6}},
                    "sensors": {"ldmrs": {"enabled": False}}}


@pytest.mark.parametrize(("item", "where"), [("freshness", "freshness"), ("=3", "=3"),
                                             ("freshness.lidar_s.x=1", "freshness.lidar_s"),
                                             ("a.b=[1, 2", "a.b")])
def test_a_bad_set_names_its_key(item: str, where: str) -> None:
    data: dict[str, Any] = {"freshness": {"lidar_s": 0.5}}
    with pytest.raises(ConfigError) as caught:
        apply_override(data, item)
    assert caught.value.issues[0].path == where


def test_the_recorded_configuration_is_used_changed_and_validated(tmp_path: Path) -> None:
    config = lms_config()
    log = DriveLog.open(write_synthetic_log(tmp_path / "drive.mcap", config, seconds=0.1).path)
    recorded, notes = replay_config(log, None, ["freshness.lidar_s=0.25"])
    assert recorded.sensors["lms_left"].port == config.sensors["lms_left"].port
    assert recorded.freshness.lidar_s == 0.25 and notes[-1] == "changed: freshness.lidar_s=0.25"
    # the recorded DBC path (relative, from another machine) is not here: the project's DBC of that name
    assert recorded.can.dbc.exists() and any("the recorded DBC imiev.dbc is not here" in n for n in notes)
    with pytest.raises(ConfigError, match="freshnes"):
        replay_config(log, None, ["freshnes.lidar_s=0.25"])
    given = tmp_path / "car.yaml"
    given.write_text(dump_config(lms_config(lms_port=2112)), encoding="utf-8")
    assert replay_config(log, str(given), [])[0].sensors["lms_left"].port == 2112


def test_a_log_without_a_configuration_needs_one(tmp_path: Path) -> None:
    from daemon.recording.writer import DriveLogWriter

    writer = DriveLogWriter(tmp_path / "bare.mcap", fsync=False)
    writer.write_json("atlascar2/decision", {"seq": 1}, 1)
    writer.close()
    with pytest.raises(ReplaySetupError, match="--config"):
        replay_config(DriveLog.open(tmp_path / "bare.mcap"), None, [])


async def test_the_command_exits_2_with_the_reason(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = write_synthetic_log(tmp_path / "drive.mcap", lms_config(), seconds=0.1)
    assert await run_hil_command(log.path, None, HilOptions(overrides=("freshness.lidar_s=-1",)),
                                 progress=False) == 2
    assert "freshness.lidar_s" in capsys.readouterr().err
    assert await run_hil_command(log.path, None, HilOptions(), interface="socketcan", channel="can0",
                                 progress=False) == 2
    assert "vcan" in capsys.readouterr().err
    assert await run_hil_command(log.path, None, HilOptions(start_s=5.0), progress=False) == 2
    assert "the window is empty" in capsys.readouterr().err


async def test_a_configuration_whose_sensor_is_another_device_is_refused(tmp_path: Path) -> None:
    from daemon.core.config import parse_config
    from daemon.replay.hil import HilReplay, can_output_for

    log = DriveLog.open(write_synthetic_log(tmp_path / "drive.mcap", lms_config(), seconds=0.1).path)
    wrong = parse_config("sensors:\n  lms_left: {kind: ldmrs, host: 127.0.0.1, port: 12002}\n"
                         "can: {interface: virtual, channel: wrong-kind}\n")
    replay = HilReplay(log, wrong, HilOptions(), can_output_for(wrong))
    with pytest.raises(ReplaySetupError, match=r"sensors\.lms_left\.kind is ldmrs"):
        await replay.start()
    assert replay.emulators == {}
