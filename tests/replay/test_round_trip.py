"""Round trip: a session recorded live from the emulated car replays fast to the live run's decisions within
`ROUND_TRIP` (docs/replay.md says why a tolerance and what it covers): the daemon with its recording tap in
this process (with an LD-MRS stall), and `atlascar2 run --record DIR` as a process of its own, stopped by
SIGTERM, whose finished log carries the lidars, the CAN bus (served over socketcand) and its decisions.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from calibration import machine_slowdown
from daemon.core.clock import SystemClock
from daemon.core.config import load_config, parse_config
from daemon.recording.reader import DriveLog
from daemon.replay.compare import ROUND_TRIP, compare_runs, outputs_of
from daemon.replay.fast import FastReplay
from ports import free_port
from sim.rig import EmulatedCar, Scenario

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "data"))

from make_sample_log import record_drive  # noqa: E402  # tests/data is not a package


@pytest.mark.timeout(240)
async def test_a_live_session_replays_fast_to_the_live_decisions(tmp_path: Path) -> None:
    path = tmp_path / "live.mcap"
    counts = await record_drive(path, 3.0, stall_at_s=1.5, stall_for_s=0.8,
                                ready_timeout_s=120.0 * machine_slowdown())
    log = DriveLog.open(path, strict=True)
    assert log.config_yaml is not None
    reference = outputs_of(log.messages(topics=["atlascar2/decision", "atlascar2/warnings"]))
    live = [json.loads(p) for k, _, p in reference if k == "decision"]
    assert len(live) == counts["decision"] > 50  # every published decision is in the log
    result = FastReplay(log, parse_config(log.config_yaml)).run()
    comparison = compare_runs(reference, result.outputs, ROUND_TRIP)
    paired = {(old["trigger"], old["trigger_recv_ns"]) for old, _, _ in comparison.pairs}
    missing = [d for d in live if d["trigger_recv_ns"] is not None
               and (d["trigger"], d["trigger_recv_ns"]) not in paired]
    assert not missing, "live decisions of trigger scans the replay did not decide on"
    shown = "\n".join(d.describe(log.start_ns or 0) for d in comparison.differences[:30])
    assert comparison.agreeing >= 0.85 * len(live), shown
    # where they differ, the live cycle saw other inputs (planned late, coalesced): never another sensor set
    # for the same inputs
    for old, new, texts in comparison.pairs:
        if any(t.startswith(("status", "sensors_used")) for t in texts):
            assert any(t.startswith(("ages_s", "sensors_left_out")) for t in texts), (old, new, texts)


@pytest.mark.timeout(300)
async def test_run_record_in_its_own_process_replays_fast_to_its_decisions(tmp_path: Path) -> None:
    """`atlascar2 run --record DIR` as a process of its own: the lidar emulators and the ECU emulator in this
    one, the CAN bus served to the daemon over socketcand on loopback (python-can's `virtual` bus does not
    cross processes). SIGTERM finishes the log, whose decisions the fast replay makes again."""
    import can

    from drivers.obd2.socketcand.server import SocketcandServer

    settings = yaml.safe_load((ROOT / "config" / "loopback.yaml").read_text())
    for sensor in settings["sensors"].values():
        sensor["port"] = free_port()
    channel = f"run-record-{os.getpid()}-{free_port()}"
    settings["can"].update(channel=channel, dbc=str(ROOT / "config" / "imiev.dbc"))
    settings["zenoh"]["listen"] = [f"tcp/127.0.0.1:{free_port()}"]
    settings["recording"] = {"chunk_interval_s": 0.2, "fsync": False}
    rig_file = tmp_path / "rig.yaml"
    rig_file.write_text(yaml.safe_dump(settings))
    socketcand_port = free_port()
    settings["can"] = {"interface": "socketcand", "channel": "atlascar2", "host": "127.0.0.1",
                       "port": socketcand_port, "dbc": str(ROOT / "config" / "imiev.dbc")}
    config_file = tmp_path / "run.yaml"
    config_file.write_text(yaml.safe_dump(settings))
    rig_config = load_config(rig_file)
    clock = SystemClock()
    rig = EmulatedCar(rig_config, Scenario(faults=()), clock)
    await rig.start()
    rig.go(clock.monotonic_ns())
    served = can.Bus(interface="virtual", channel=channel)
    server = await SocketcandServer(served, "atlascar2", "127.0.0.1", socketcand_port).start()
    record_dir = tmp_path / "logs"
    proc = subprocess.Popen([sys.executable, "-m", "daemon.cli", "run", "--config", str(config_file),
                             "--record", str(record_dir)], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = asyncio.get_running_loop().time() + 120 * machine_slowdown()
        while not any(f.stat().st_size > 400_000 for f in record_dir.glob("*.mcap")):
            assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
            assert asyncio.get_running_loop().time() < deadline, "no recording grew"
            await asyncio.sleep(0.1)
        proc.send_signal(signal.SIGTERM)
        await asyncio.to_thread(proc.wait, 30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        stderr = proc.stderr.read() if proc.stderr else ""
        if proc.stderr is not None:
            proc.stderr.close()
        await server.close()
        served.shutdown()
        await rig.stop()
    assert proc.returncode == 0, stderr
    files = sorted(record_dir.glob("atlascar2_*.mcap"))
    assert len(files) == 1
    log = DriveLog.open(files[0], strict=True)  # finished: summary and footer
    assert log.files[0].complete and log.config_yaml is not None
    counts = log.message_counts()
    assert all(counts[f"/lidar/{name}/rx"] > 0 for name in rig_config.enabled_sensors), counts
    assert counts["/can/atlascar2"] > 100, counts
    health = [m.value() for m in log.messages(topics=["atlascar2/health"])]  # type: ignore[union-attr]
    assert health and health[-1]["components"]["recorder"]["state"] == "recording"
    assert str(files[0]) in health[-1]["components"]["recorder"]["device"]["file"]
    reference = outputs_of(log.messages(topics=["atlascar2/decision", "atlascar2/warnings"]))
    live = [json.loads(p) for k, _, p in reference if k == "decision"]
    assert len(live) > 20, "the daemon decided nothing"
    result = FastReplay(log, parse_config(log.config_yaml)).run()
    comparison = compare_runs(reference, result.outputs, ROUND_TRIP)
    paired = {(old["trigger"], old["trigger_recv_ns"]) for old, _, _ in comparison.pairs}
    assert all((d["trigger"], d["trigger_recv_ns"]) in paired for d in live if d["trigger_recv_ns"] is not None)
    shown = "\n".join(d.describe(log.start_ns or 0) for d in comparison.differences[:30])
    assert comparison.agreeing >= 0.85 * len(live), shown


def test_run_record_into_a_directory_it_cannot_make_exits_2(tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    from daemon.cli import main

    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["run", "--config", str(ROOT / "config" / "loopback.yaml"), "--record", str(blocker / "x")]) == 2
    assert "--record" in capsys.readouterr().err
