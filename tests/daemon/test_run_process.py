"""`atlascar2 run` in its own process: as systemd runs it (READY over a fake NOTIFY_SOCKET, `atlascar2 listen`
from a third process, SIGTERM ends it with exit 0 within 2 s with the lidars told to stop); reading the car's
CAN bus from the ECU emulator in another process over socketcand, broadcast frames and OBD-II, and publishing
what it read; and processes with Zenoh sessions exit cleanly, every time (zenoh 1.10 hangs or aborts at exit
when entities are left declared).

The lidar emulators run in this process. In the SIGTERM test the daemon's CAN bus is a `virtual` one of its own
(python-can's virtual bus does not cross processes), so it sees no vehicle speed and decides nothing: what is
tested there is the process's life; planning is test_daemon_loopback.py's and the socketcand test's.
"""

from __future__ import annotations

import asyncio
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import yaml

from calibration import machine_slowdown
from daemon.commands.listener import Listener
from daemon.core.clock import SystemClock
from daemon.core.config import load_config
from daemon.runtime import messages as m
from ecu_process import CHANNEL, ecu_emulator
from ports import free_port
from sim.rig import EmulatedCar, Scenario

ROOT = Path(__file__).resolve().parents[2]
SLOWDOWN = machine_slowdown()


def _config_file(tmp_path: Path, **sections: dict[str, object]) -> Path:
    """config/loopback.yaml on free ports, CAN on a private virtual channel; `sections` update its sections."""
    settings = yaml.safe_load((ROOT / "config" / "loopback.yaml").read_text())
    for sensor in settings["sensors"].values():
        sensor["port"] = free_port()
    settings["can"].update(channel=f"run-test-{os.getpid()}", dbc=str(ROOT / "config" / "imiev.dbc"))
    settings["zenoh"]["listen"] = [f"tcp/127.0.0.1:{free_port()}"]
    settings["daemon"] = {"ready_timeout_s": 2.0}
    for name, values in sections.items():
        settings.setdefault(name, {}).update(values)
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
                             "--color", "never"], cwd=ROOT, capture_output=True, text=True, timeout=60 * SLOWDOWN)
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


def _spawn_run(path: Path) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "daemon.cli", "run", "--config", str(path)], cwd=ROOT,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)


def _end(proc: subprocess.Popen[str]) -> str:
    """SIGTERM (SIGKILL after 10 s); its stderr."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        _, stderr = proc.communicate(timeout=10 * SLOWDOWN)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, stderr = proc.communicate()
    return stderr or ""


def _open_when_listening(listener: Listener, proc: subprocess.Popen[str], timeout_s: float) -> None:
    """The daemon listens on Zenoh once its kernels are loaded: retry until then (blocking, call in a thread)."""
    import zenoh

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            listener.open()
            return
        except zenoh.ZError:
            listener.close()
            if proc.poll() is not None or time.monotonic() > deadline:
                raise
            time.sleep(0.1)


# Broadcast: speed, steering and gear from the DBC's frames. OBD-II only (`--no-broadcast`): the speed comes from
# PID 0x0D answers to the daemon's polls, which cross the socketcand link both ways; no steering angle then.
@pytest.mark.timeout(300)
@pytest.mark.parametrize(("source", "speed_kmh", "steering_wheel_deg"),
                         [("broadcast", 36.0, -45.0), ("obd", 18.0, None)])
async def test_run_plans_on_the_ecu_emulator_of_another_process_read_over_socketcand(
        tmp_path: Path, source: str, speed_kmh: float, steering_wheel_deg: float | None) -> None:
    args = ["--speed-kmh", str(speed_kmh), "--steering-deg", str(steering_wheel_deg or 0.0), "--gear", "D",
            "--period-scale", str(max(1.0, SLOWDOWN / 8))]
    if steering_wheel_deg is None:
        args.append("--no-broadcast")
    loose = min(5.0, 0.5 * SLOWDOWN)  # what crosses is tested here, not the freshness limits (test_daemon_loopback)
    with ecu_emulator(*args) as ecu:
        path = _config_file(tmp_path, can={"interface": "socketcand", "channel": CHANNEL, "host": "127.0.0.1",
                                           "port": ecu.port, "obd": {"timeout_s": loose}},
                            freshness={"speed_s": loose, "steering_s": loose, "gear_s": loose})
        config = load_config(path)
        # The lidars, in this process, see the road the ECU drives on (the rig's own ECU stays silent).
        rig_can = config.can.model_copy(update={"interface": "virtual", "host": None, "port": None,
                                                "channel": f"rig-{os.getpid()}"})
        rig = EmulatedCar(config.model_copy(update={"can": rig_can}),
                          Scenario(faults=(), speed_mps=speed_kmh / 3.6, steering_wheel_deg=steering_wheel_deg or 0.0),
                          SystemClock())
        await rig.start()
        rig.silence_ecu()
        proc = _spawn_run(path)
        listener = Listener(list(config.zenoh.listen), config.zenoh.key_prefix)
        received: list[tuple[str, Any]] = []

        def of(name: str) -> list[Any]:
            return [msg for key, msg in received if key == name]

        def enough() -> bool:
            return (len(of("decision")) >= 25 and any(v.speed_mps.value is not None for v in of("vehicle"))
                    and any(h.components["can"].state == "ok" for h in of("health")))

        try:
            await asyncio.to_thread(_open_when_listening, listener, proc, 120.0 * SLOWDOWN)
            rig.go(SystemClock().monotonic_ns())
            deadline = time.monotonic() + 60.0 * SLOWDOWN
            while not enough():
                assert proc.poll() is None, f"the daemon exited ({proc.returncode})"
                assert time.monotonic() < deadline, f"not 25 decisions within 60 s: {received[-5:]}"
                for key, payload in listener.poll():
                    name = key.split("/", 1)[1]
                    received.append((name, m.decode(name, payload)))
                await asyncio.sleep(0.05)
        finally:
            listener.close()
            stderr = _end(proc)
            await rig.stop()
    assert proc.returncode == 0 and "Traceback" not in stderr, stderr
    speed = speed_kmh / 3.6
    vehicle = [v for v in of("vehicle") if v.speed_mps.value is not None]
    assert vehicle, of("vehicle")
    assert all(v.speed_mps.value == pytest.approx(speed, abs=0.01) and v.speed_mps.source == source for v in vehicle)
    decisions = of("decision")
    assert all(d.vehicle_speed_mps == pytest.approx(speed, abs=0.01) for d in decisions)
    if steering_wheel_deg is not None:
        road_wheel_deg = math.degrees(config.vehicle.road_wheel_from_steering_wheel(math.radians(steering_wheel_deg)))
        assert all(v.steering_wheel_deg.value == pytest.approx(steering_wheel_deg, abs=0.01)
                   and v.gear.value == "D" for v in vehicle)
        assert all(d.road_wheel_deg == pytest.approx(road_wheel_deg, abs=0.01) for d in decisions)
    else:  # OBD-II has no steering angle: the decisions say so, and the warning that the scans moved straight
        assert all(v.steering_wheel_deg.value is None for v in vehicle)
        assert all(d.road_wheel_deg is None for d in decisions)
    assert any(d.status == "full" for d in decisions)
    can = [h.components["can"] for h in of("health") if h.components["can"].state == "ok"]
    assert all(c.reason == f"speed from {source}" for c in can), can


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
