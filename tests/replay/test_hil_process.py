"""The laptop's HIL replay end to end: `run_hil_command` (what `atlascar2 replay LOG --socketcand ...` runs)
serves a recorded drive, the lidars from the emulators on loopback and the CAN bus over the project's
socketcand server, and `atlascar2 run`, unchanged and in a process of its own, reads them with its own
drivers (TCP, python-can's socketcand interface) from the configuration the replay wrote, and publishes its
decisions on Zenoh, where this test reads them as `atlascar2 listen` does."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from livedrive import LiveDrive, private_config

from calibration import machine_slowdown
from daemon.commands.listener import Listener
from daemon.core.config import load_config
from daemon.core.config.loader import dump_config
from daemon.replay.hil import HilOptions, HilReplay, run_hil_command
from daemon.runtime import messages as m
from ports import free_port

pytestmark = pytest.mark.timeout(180)
ROOT = Path(__file__).resolve().parents[2]
ATLASCAR2 = """
import importlib.util, sys
from daemon import cli
cli.COMMANDS = tuple(name for name in cli.COMMANDS if importlib.util.find_spec(name) is not None)
sys.exit(cli.main(sys.argv[1:]))
"""
"""`atlascar2`: the project's CLI (`daemon.cli.main`), less a subcommand module that is not there yet
(`daemon.commands.replay` comes with the replay command's branch; until the two meet, `python -m daemon.cli`
cannot build its parser). Once every module exists this is exactly `atlascar2`."""


async def test_atlascar2_run_in_another_process_decides_on_the_replayed_drive(recorded_drive: LiveDrive,
                                                                              tmp_path: Path) -> None:
    config = private_config(recorded_drive.config)
    config_path = tmp_path / "replay.yaml"
    config_path.write_text(dump_config(config), encoding="utf-8")
    daemon_path = tmp_path / "daemon.yaml"
    options = HilOptions(serve_socketcand=("127.0.0.1", free_port()), daemon_config_out=daemon_path)
    started: dict[str, Any] = {}

    def start_daemon(replay: HilReplay, path: Path) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        env.pop("NOTIFY_SOCKET", None)
        started["stderr"] = stderr = (tmp_path / "daemon.stderr").open("w")
        started["proc"] = subprocess.Popen([sys.executable, "-c", ATLASCAR2, "run", "--config", str(path)],
                                           cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=stderr)

    daemon_config = None
    listener: Listener | None = None
    decisions: list[m.Decision] = []

    async def listen() -> None:
        nonlocal listener
        while daemon_config is None:
            await asyncio.sleep(0.05)
        while listener is None:  # the daemon's Zenoh endpoint opens once its process has started
            attempt = Listener(list(daemon_config.zenoh.listen), daemon_config.zenoh.key_prefix, keys="decision")
            try:
                await asyncio.to_thread(attempt.open)
                listener = attempt
            except Exception:  # zenoh's ZError: nothing listens there yet
                attempt.close()
                await asyncio.sleep(0.2)
        while True:
            for _, payload in listener.poll():
                decisions.append(m.decode("decision", payload))
            await asyncio.sleep(0.02)

    async def replay() -> int:
        nonlocal daemon_config

        def ready(replay: HilReplay, path: Path) -> None:
            nonlocal daemon_config
            daemon_config = load_config(path)
            start_daemon(replay, path)

        return await run_hil_command(recorded_drive.log_path, config_path, options, progress=False, on_ready=ready)

    listening = asyncio.create_task(listen())
    try:
        code = await asyncio.wait_for(replay(), 120 * machine_slowdown())  # a cold numba cache: ~30 s
        await asyncio.sleep(0.3)
        for _, payload in listener.poll() if listener is not None else []:
            decisions.append(m.decode("decision", payload))
    finally:
        listening.cancel()
        await asyncio.gather(listening, return_exceptions=True)
        if listener is not None:
            listener.close()
        proc = started.get("proc")
        if proc is not None:
            proc.send_signal(signal.SIGTERM)
            await asyncio.to_thread(proc.wait, timeout=20 * machine_slowdown())
            started["stderr"].close()
    stderr = (tmp_path / "daemon.stderr").read_text()
    assert code == 0
    assert proc.returncode == 0, stderr
    assert daemon_config is not None and daemon_config.can.interface == "socketcand"
    live = [d for d in recorded_drive.decisions if d.trigger == "lms_left"]
    full = [d for d in decisions if d.trigger == "lms_left" and d.status == "full"]
    # the daemon's start-up in its own process (numba kernels from the cache) is not part of the drive: the
    # replay waited for it; what it decided on the drive is most of what the live daemon decided
    assert len(full) >= 0.8 * len(live), f"{len(full)} full decisions over the replay, {len(live)} live"
    assert all(set(d.sensors_used) == {"lms_left", "lms_right", "ldmrs"} for d in full)
    top = max(d.vehicle_speed_mps for d in live)
    assert max(d.vehicle_speed_mps for d in full) == pytest.approx(top, abs=0.05)  # the speed, over socketcand
