"""`atlascar2 run` as systemd runs it, in its own process: READY over a fake NOTIFY_SOCKET, `atlascar2 listen`
from a third process, SIGTERM ends it with exit 0 within 2 s with the lidars told to stop; and processes with
Zenoh sessions exit cleanly, every time (zenoh 1.10 hangs or aborts at exit when entities are left declared).

The lidar emulators run in this process; the daemon's CAN bus is a `virtual` one of its own (python-can's
virtual bus does not cross processes), so it sees no vehicle speed and decides nothing: what is tested here is
the process's life, not planning (test_daemon_loopback.py does that).
"""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from calibration import machine_slowdown
from daemon.core.clock import SystemClock
from daemon.core.config import load_config
from ports import free_port
from sim.rig import EmulatedCar, Scenario

ROOT = Path(__file__).resolve().parents[2]



def _config_file(tmp_path: Path) -> Path:
    settings = yaml.safe_load((ROOT / "config" / "loopback.yaml").read_text())
    for sensor in settings["sensors"].values():
        sensor["port"] = free_port()
    settings["can"].update(channel=f"run-test-{os.getpid()}", dbc=str(ROOT / "config" / "imiev.dbc"))
    settings["zenoh"]["listen"] = [f"tcp/127.0.0.1:{free_port()}"]
    settings["daemon"] = {"ready_timeout_s": 2.0}
    path = tmp_path / "daemon.yaml"
    path.write_text(yaml.safe_dump(settings))
    return path


def _env(notify: str) -> dict[str, str]:
    env = dict(os.environ, NOTIFY_SOCKET=notify, PYTHONUNBUFFERED="1")
    env.pop("WATCHDOG_USEC", None)
    return env


async def _datagrams(sock: socket.socket, until: str, timeout_s: float, proc: subprocess.Popen[str]) -> list[str]:
    got: list[str] = []
    deadline = time.monotonic() + timeout_s
    while not any(until in g for g in got):
        if proc.poll() is not None:
            stderr = proc.stderr.read() if proc.stderr else ""
            pytest.fail(f"the daemon exited ({proc.returncode}) before {until}: {stderr}")
        if time.monotonic() > deadline:
            pytest.fail(f"no {until} within {timeout_s:.0f} s: {got}")
        try:
            got.append(sock.recv(4096).decode())
        except BlockingIOError:
            await asyncio.sleep(0.05)
    return got


@pytest.mark.timeout(180)
async def test_sigterm_stops_the_daemon_within_2_s_with_exit_0_and_the_lidars_told_to_stop(tmp_path: Path) -> None:
    path = _config_file(tmp_path)
    config = load_config(path)
    rig = EmulatedCar(config, Scenario(faults=()), SystemClock())
    notify = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(notify)
    sock.setblocking(False)
    await rig.start()
    proc = subprocess.Popen([sys.executable, "-m", "daemon.cli", "run", "--config", str(path)], cwd=ROOT,
                            env=_env(notify), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        got = await _datagrams(sock, "READY=1", 90.0 * machine_slowdown(), proc)
        assert any(g.startswith("STATUS=") for g in got)
        ldmrs = rig.emulators["ldmrs"]
        assert getattr(ldmrs, "measuring", False)
        listen = await asyncio.to_thread(
            subprocess.run, [sys.executable, "-m", "daemon.cli", "listen", "--config", str(path), "--seconds", "2",
                             "--color", "never"], cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert listen.returncode == 0, listen.stderr
        assert "health" in listen.stdout and "no_decision" in listen.stdout, listen.stdout
        assert "vehicle_speed" in listen.stdout or "vehicle speed" in listen.stdout, listen.stdout
        started = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        while proc.poll() is None and time.monotonic() - started < 10.0 * machine_slowdown():
            await asyncio.sleep(0.01)  # the emulators go on serving meanwhile: the goodbyes need answers
        took = time.monotonic() - started
        assert proc.returncode == 0, proc.stderr.read() if proc.stderr else ""
        assert took <= 2.0 * machine_slowdown(), f"SIGTERM took {took:.2f} s"
        stderr = proc.stderr.read() if proc.stderr else ""
        assert "Traceback" not in stderr and "FATAL" not in stderr, stderr
        assert not ldmrs.measuring  # type: ignore[attr-defined]  # the daemon started it, the daemon stopped it
        tail = []
        while True:
            try:
                tail.append(sock.recv(4096).decode())
            except BlockingIOError:
                break
        assert any(t.startswith("STOPPING=1") for t in tail), tail
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        for stream in (proc.stdout, proc.stderr):
            if stream is not None:
                stream.close()
        sock.close()
        await rig.stop()


_SESSION_EXIT = """
import json, sys, time
from daemon.core.config.schema import Zenoh
from daemon.commands.listener import Listener
from daemon.runtime.messages import MinDist
from daemon.service.publisher import ZenohApi
endpoint = sys.argv[1]
api = ZenohApi(Zenoh(listen=(endpoint,)))
api.open()
listener = Listener([endpoint], "atlascar2")
listener.open()
# A sample published before the subscription has reached the publisher's session is not routed: wait for that
# (one probe at a time) so that the count below is about delivery, not about start-up on a loaded machine.
deadline = time.monotonic() + 10.0
while not listener.poll(0.05) and time.monotonic() < deadline:
    api.publish("min_dist_to_obstacles", MinDist(stamp_ns=0, wall_ns=0, seq=-1, min_dist_to_obstacles_m=1.0))
got = []
for seq in range(20):
    api.publish("min_dist_to_obstacles", MinDist(stamp_ns=seq, wall_ns=0, seq=seq, min_dist_to_obstacles_m=1.0))
    got += listener.poll(0.01)
deadline = time.monotonic() + 5.0
def counted():
    return [p for _, p in got if json.loads(p)["seq"] >= 0]  # probes still in flight are not counted
while len(counted()) < 20 and time.monotonic() < deadline:
    got += listener.poll(0.05)
listener.close()
api.close()
print(len(counted()))
"""


@pytest.mark.timeout(240)
def test_processes_with_zenoh_sessions_exit_cleanly_every_time() -> None:
    runs = 12  # the abort seen with zenoh 1.10 came about once in 12 exits
    for run in range(runs):
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        done = subprocess.run([sys.executable, "-c", _SESSION_EXIT, endpoint], cwd=ROOT, capture_output=True,
                              text=True, timeout=30 * machine_slowdown())
        assert done.returncode == 0, f"run {run}: exit {done.returncode}: {done.stderr[-2000:]}"
        assert "FATAL" not in done.stderr and "panicked" not in done.stderr, done.stderr
        assert done.stdout.split() == ["20"], f"run {run}: {done.stdout!r} {done.stderr[-500:]}"
