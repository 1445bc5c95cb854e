"""`atlascar2 run` against the ECU emulator in another process over a real SocketCAN vcan bus (in CI: inside the
qemu VM, tests/harness/test_socketcan_vm.py).

The daemon runs with no lidar enabled: its vehicle-state mode, in which nothing is planned and numba is never
imported (JIT compiling under the VM's emulation takes minutes; the planning side is tested natively over
loopback). What this shows is the car's own path: python-can's `socketcan` interface on a kernel bus with
receive filters, the DBC decode and OBD-II polling across processes, the vehicle state and health published
on Zenoh, READY over a fake NOTIFY_SOCKET, and SIGTERM ending the process with exit 0. Timeouts scale with the
machine's slowdown as in test_driver_vcan.py; no duration is asserted. Light imports only (no numba).
"""

from __future__ import annotations

import json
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
from ports import free_port

ROOT = Path(__file__).resolve().parents[2]
SLOWDOWN = machine_slowdown()
ANSWER_TIMEOUT_S = min(5.0, 0.5 * SLOWDOWN)
PERIOD_SCALE = max(1.0, SLOWDOWN / 8)
START_TIMEOUT_S = 120.0 + 20.0 * SLOWDOWN
"""Python, python-can, cantools, zenoh and msgspec imported under emulation, then the first frames."""
pytestmark = [pytest.mark.vcan, pytest.mark.timeout(int(120 + 3 * START_TIMEOUT_S))]



def _config(tmp_path: Path, channel: str) -> tuple[Path, str]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    limit = min(5.0, max(0.25, PERIOD_SCALE))
    settings = {
        "sensors": {},
        "can": {"interface": "socketcan", "channel": channel, "dbc": str(ROOT / "config" / "imiev.dbc"),
                "obd": {"timeout_s": ANSWER_TIMEOUT_S, "multi_frame_timeout_s": ANSWER_TIMEOUT_S, "poll_hz": 5.0,
                        "probe_retry_s": 1.0}},
        "freshness": {"speed_s": limit, "steering_s": limit, "gear_s": limit},
        "zenoh": {"listen": [endpoint], "multicast_scouting": False},
        "daemon": {"ready_timeout_s": min(START_TIMEOUT_S, 600.0), "health_hz": 2.0},  # the schema's maximum
    }
    path = tmp_path / "vcan.yaml"
    path.write_text(yaml.safe_dump(settings))
    return path, endpoint


def _recv(sock: socket.socket, until: str, timeout_s: float, proc: subprocess.Popen[bytes]) -> list[str]:
    got: list[str] = []
    deadline = time.monotonic() + timeout_s
    while not any(until in g for g in got):
        assert proc.poll() is None, f"the daemon exited ({proc.returncode}) before {until}"
        assert time.monotonic() < deadline, f"no {until} within {timeout_s:.0f} s: {got}"
        try:
            got.append(sock.recv(4096).decode())
        except TimeoutError:
            continue
    return got


def test_the_daemon_reads_the_emulated_car_over_vcan_and_publishes_it(vcan_channel: str, tmp_path: Path) -> None:
    import zenoh

    path, endpoint = _config(tmp_path, vcan_channel)
    notify = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(notify)
    sock.settimeout(1.0)
    ecu = subprocess.Popen([sys.executable, "-m", "drivers.obd2.emulator", "--interface", "socketcan", "--channel",
                            vcan_channel, "--speed-kmh", "18", "--gear", "D", "--flow-control-timeout",
                            str(ANSWER_TIMEOUT_S), "--period-scale", str(PERIOD_SCALE)],
                           stdout=subprocess.DEVNULL, cwd=ROOT)
    env = dict(os.environ, NOTIFY_SOCKET=notify)
    env.pop("WATCHDOG_USEC", None)
    daemon = subprocess.Popen([sys.executable, "-m", "daemon.cli", "run", "--config", str(path)], cwd=ROOT, env=env)
    session = None
    try:
        got = _recv(sock, "READY=1", START_TIMEOUT_S, daemon)
        assert any("vehicle speed known" in g for g in got), got  # ready on a fresh speed, not the timeout
        config = zenoh.Config()
        config.insert_json5("mode", '"client"')
        config.insert_json5("scouting/multicast/enabled", "false")
        config.insert_json5("connect/endpoints", json.dumps([endpoint]))
        session = zenoh.open(config)
        deadline = time.monotonic() + START_TIMEOUT_S
        latest: dict[str, dict] = {}
        while time.monotonic() < deadline and not {"vehicle", "health"} <= latest.keys():
            for reply in session.get("atlascar2/**", timeout=5.0 * SLOWDOWN):
                if reply.ok is not None:
                    latest[str(reply.ok.key_expr).split("/", 1)[1]] = json.loads(reply.ok.payload.to_bytes())
            time.sleep(0.5)
        assert {"vehicle", "health", "status", "config"} <= latest.keys(), sorted(latest)
        speed = latest["vehicle"]["speed_mps"]
        assert speed["value"] == pytest.approx(5.0, abs=0.1) and speed["source"] in ("broadcast", "obd"), speed
        assert latest["vehicle"]["gear"]["value"] == "D"
        can = latest["health"]["components"]["can"]
        assert can["state"] == "ok" and can["device"]["bus"] == f"socketcan:{vcan_channel}", can
        assert "decision" not in latest and latest["status"]["decisions"] == 0  # no lidar: nothing planned
        session.close()
        session = None
        daemon.send_signal(signal.SIGTERM)
        assert daemon.wait(timeout=30.0 * SLOWDOWN) == 0
    finally:
        if session is not None:
            session.close()
        for proc in (daemon, ecu):
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
        sock.close()
