"""Benchmark: the daemon end to end, three processes on loopback, as on the car.

1. emulators: two LMS151 at 50 Hz and the LD-MRS at 12.5 Hz (`sim.rig.EmulatedCar`, the demo's road), each
   noting the CLOCK_MONOTONIC time at which a scan's last byte left it (written to the socket), and the
   i-MiEV ECU emulator at the car's frame rates on a python-can `virtual` bus, served over socketcand on
   127.0.0.1 (`drivers.obd2.socketcand`);
2. the daemon: `atlascar2 run`, its own process, reading the lidars over TCP and the CAN bus through
   python-can's `socketcand` interface (`can.interface: socketcand`; on the car it is `socketcan` on can0);
3. a Zenoh subscriber (as `atlascar2 listen`) noting when each decision arrives.

Figures: scan-to-decision latency (the trigger scan's last byte leaving the emulator -> its decision arriving
at the subscriber, matched through the decision's `trigger_recv_ns`), p50 and p99, beside the cycle's own
compute time in the same run (the decision's `compute_ms`); the daemon's CPU (the whole process, its
socketcand client included) as a share of one core, and per thread; start to first decision with a warm
numba cache (the daemon's spawn to the first decision's planning instant). Goals: latency p50 <= cycle p50 +
0.5 ms, p99 <= 3 ms; CPU <= 15 %; start <= 5 s.

The floor, in the same run: a bare Zenoh put -> callback between two Python processes (a peer publishing a
decision-sized payload at 50 Hz, a client subscriber), as the daemon and the subscriber are connected.

    .venv/bin/python bench/e2e.py            # 60 s of measurement
    .venv/bin/python bench/e2e.py --quick    # 10 s

Ends with one JSON line of the figures.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from machine import calibration_s  # noqa: E402  # bench/machine.py

SCAN_BYTES = 1000  # a streamed scan telegram is several kB; start-up replies are tens of bytes
TICKS = os.sysconf("SC_CLK_TCK")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def write_configs(directory: Path) -> tuple[Path, dict[str, Any]]:
    """The emulators' configuration (CAN on a `virtual` bus) and the settings the daemon's is made from."""
    settings = yaml.safe_load((ROOT / "config" / "loopback.yaml").read_text())
    for sensor in settings["sensors"].values():
        sensor["port"] = free_port()
    settings["can"].update(channel="e2e-bench", dbc=str(ROOT / "config" / "imiev.dbc"))
    settings["zenoh"]["listen"] = [f"tcp/127.0.0.1:{free_port()}"]
    path = directory / "emulators.yaml"
    path.write_text(yaml.safe_dump(settings))
    return path, settings


def write_daemon_config(directory: Path, settings: dict[str, Any], can_port: int) -> Path:
    """The daemon's: the same, with the CAN bus read from the emulators' socketcand server."""
    daemon = dict(settings, can=dict(settings["can"], interface="socketcand", host="127.0.0.1", port=can_port))
    path = directory / "daemon.yaml"
    path.write_text(yaml.safe_dump(daemon))
    return path


# ------------------------------------------------------------------------------------------------- roles
async def emulators(config_path: Path, out: Path) -> None:
    """Serve the lidars and the CAN bus until SIGTERM; note each scan's send time per sensor."""
    import can

    from daemon.core.clock import SystemClock
    from daemon.core.config import load_config
    from drivers.obd2.socketcand.thread import ServerThread
    from sim.rig import EmulatedCar, Scenario

    config = load_config(config_path)
    rig = EmulatedCar(config, Scenario(faults=()), SystemClock())
    await rig.start()
    sent: dict[str, list[int]] = {name: [] for name in rig.emulators}
    for name, emulator in rig.emulators.items():
        original = emulator._send  # the one place a telegram is written

        async def timed(client: Any, telegram: bytes, original: Any = original, log: list[int] = sent[name]) -> None:
            # `_send` writes at once (no fault injected here), then awaits the drain: the time before it is the
            # time the bytes go to the kernel, microseconds before write() returns
            stamp = time.monotonic_ns()
            await original(client, telegram)
            if len(telegram) > SCAN_BYTES:
                log.append(stamp)

        emulator._send = timed  # type: ignore[method-assign]
    # the ECU emulator's bus, served to the daemon's process (a bus handle of its own, as the emulator's CLI)
    with can.Bus(interface="virtual", channel=config.can.channel) as served, \
            ServerThread(served, config.can.channel, "127.0.0.1", 0) as server:
        rig.go(time.monotonic_ns())
        stop = asyncio.Event()
        asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, stop.set)
        print(f"READY {server.port}", flush=True)
        await stop.wait()
        summary = server.status().summary()
    await rig.stop()
    out.write_text(json.dumps({"sent": sent, "socketcand": summary}))


def _open_listener(endpoints: list[str], prefix: str, keys: str, until: float) -> Any:
    import zenoh

    from daemon.commands.listener import Listener

    listener = Listener(endpoints, prefix, keys)
    while True:  # the daemon listens only once its kernels are loaded
        try:
            listener.open()
            return listener
        except zenoh.ZError:
            listener.close()
            if time.monotonic() > until:
                raise
            time.sleep(0.05)


def subscriber(config_path: Path, out: Path, seconds: float, keys: str) -> None:
    """Note (arrival, trigger_recv_ns, stamp_ns, compute_ms, trigger, status, size) of every decision."""
    from daemon.core.config import load_config
    from daemon.runtime.messages import decode

    config = load_config(config_path)
    end = time.monotonic() + seconds
    listener = _open_listener(list(config.zenoh.listen), config.zenoh.key_prefix, keys, end)
    rows = []
    stopping: list[int] = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(1))
    print("READY", flush=True)
    try:
        while time.monotonic() < end and not stopping:
            for key, payload, arrived in listener.poll_stamped(0.1):  # arrival: in Zenoh's callback
                if key.endswith("/decision"):
                    d: Any = decode("decision", payload)
                    rows.append((arrived, d.trigger_recv_ns or 0, d.stamp_ns, d.compute_ms, d.trigger, d.status,
                                 len(payload)))
    finally:
        listener.close()
    out.write_text(json.dumps(rows))


PING_PREFIX = "e2e-ping"


def ping_publisher(endpoint: str, seconds: float, size: int) -> None:
    """The floor: a peer session (as the daemon's) putting a `size`-byte payload at 50 Hz, stamped inside."""
    import zenoh

    from daemon.core.config.schema import Zenoh
    from daemon.service.publisher import zenoh_config

    session = zenoh.open(zenoh_config(Zenoh(listen=(endpoint,))))
    publisher = session.declare_publisher(f"{PING_PREFIX}/ping", encoding=zenoh.Encoding.APPLICATION_JSON,
                                          express=True)
    try:
        deadline = time.monotonic() + 60.0
        while not publisher.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        padding = b" " * max(0, size - 20)
        end = time.monotonic() + seconds
        next_t = time.monotonic()
        while time.monotonic() < end:
            next_t += 0.02
            time.sleep(max(0.0, next_t - time.monotonic()))
            publisher.put(b"%020d" % time.monotonic_ns() + padding)
    finally:
        publisher.undeclare()
        session.close()


def ping_subscriber(endpoint: str, out: Path, seconds: float) -> None:
    listener = _open_listener([endpoint], PING_PREFIX, "ping", time.monotonic() + 60.0)
    stopping: list[int] = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(1))
    print("READY", flush=True)
    delays = []
    end = time.monotonic() + seconds
    try:
        while time.monotonic() < end and not stopping:
            for _key, payload, arrived in listener.poll_stamped(0.1):
                delays.append((arrived - int(payload[:20])) / 1e6)
    finally:
        listener.close()
    out.write_text(json.dumps(delays))


# ------------------------------------------------------------------------------------------- coordinator
def cpu_ticks(pid: int, tid: int | None = None) -> int:
    path = f"/proc/{pid}/stat" if tid is None else f"/proc/{pid}/task/{tid}/stat"
    fields = Path(path).read_text().rsplit(")", 1)[1].split()
    return int(fields[11]) + int(fields[12])  # utime + stime


def thread_ticks(pid: int) -> dict[str, int]:
    """CPU ticks per thread name: Zenoh's threads are named; Python's all bear the process's name, so the main
    thread (the event loop) is told apart by its id and the others are summed as `python threads`."""
    out: dict[str, int] = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            tid = int(task.name)
            name = (task / "comm").read_text().strip()
            if tid == pid:
                name = "main (event loop)"
            elif name.startswith("python"):
                name = "python threads"
            out[name] = out.get(name, 0) + cpu_ticks(pid, tid)
        except OSError:
            continue
    return out


def spawn(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, __file__, *args], cwd=ROOT, stdout=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"))


def read_line(proc: subprocess.Popen[str], prefix: str, timeout_s: float) -> str:
    assert proc.stdout is not None
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if line.startswith(prefix):
            return line.strip()
        if not line and proc.poll() is not None:
            break
    raise SystemExit(f"bench/e2e.py: no {prefix!r} from {proc.args} within {timeout_s:g} s")


def stop(proc: subprocess.Popen[str], timeout_s: float = 10.0) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    if proc.stdout is not None:
        proc.stdout.close()


def reap(procs: list[subprocess.Popen[str]]) -> None:
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()


def pct(values: Any, q: float) -> float:
    values = np.asarray(values, dtype=float)
    return round(float(np.percentile(values, q)), 3) if values.size else float("nan")


def ping(seconds: float, size: int) -> dict[str, Any]:
    """The bare Zenoh put -> callback floor, between two processes, as the daemon and its subscriber."""
    with tempfile.TemporaryDirectory(prefix="atlascar2-e2e-ping-") as tmp:
        out = Path(tmp) / "ping.json"
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        pub = subprocess.Popen([sys.executable, __file__, "--role", "ping-publisher", "--endpoint", endpoint,
                                "--seconds", str(seconds), "--size", str(size)], cwd=ROOT)
        sub = spawn("--role", "ping-subscriber", "--endpoint", endpoint, "--out", str(out),
                    "--seconds", str(seconds + 30.0))
        try:
            read_line(sub, "READY", 60)
            pub.wait(seconds + 60.0)
            stop(sub)
            delays = np.asarray(json.loads(out.read_text()))
        finally:
            if pub.poll() is None:
                pub.kill()
                pub.wait()
            reap([sub])
    delays = delays[len(delays) // 10:]  # the first puts meet a fresh session
    return {"ping_ms_p50": pct(delays, 50), "ping_ms_p99": pct(delays, 99), "ping_samples": int(delays.size),
            "ping_payload_bytes": size}


def coordinate(seconds: float, settle_s: float, keys: str,
               daemon_command: list[str] | None = None) -> dict[str, Any]:
    """One measurement; `daemon_command` replaces `atlascar2 run` (experiments: a variant of the daemon)."""
    subprocess.run([sys.executable, "-m", "daemon.cli", "warm-up", "--config", str(ROOT / "config" / "loopback.yaml")],
                   cwd=ROOT, check=True, capture_output=True)  # a warm cache, as after installation
    with tempfile.TemporaryDirectory(prefix="atlascar2-e2e-") as tmp:
        work = Path(tmp)
        emulator_config, settings = write_configs(work)
        emu = spawn("--role", "emulators", "--config", str(emulator_config), "--out", str(work / "sent.json"))
        procs = [emu]
        try:
            can_port = int(read_line(emu, "READY", 60).split()[1])
            config = write_daemon_config(work, settings, can_port)
            spawned_ns = time.monotonic_ns()
            command = daemon_command or [sys.executable, "-m", "daemon.cli", "run"]
            nav = subprocess.Popen([*command, "--config", str(config)], cwd=ROOT, stdout=subprocess.PIPE,
                                   text=True, env=dict(os.environ, PYTHONUNBUFFERED="1"))
            procs.append(nav)
            total = settle_s + seconds + 30.0
            sub = spawn("--role", "subscriber", "--config", str(config), "--out", str(work / "rows.json"),
                        "--seconds", str(total), "--keys", keys)
            procs.append(sub)
            read_line(sub, "READY", 60)
            time.sleep(settle_s)
            cpu0, t0, threads0 = cpu_ticks(nav.pid), time.monotonic_ns(), thread_ticks(nav.pid)
            time.sleep(seconds)
            cpu1, t1, threads1 = cpu_ticks(nav.pid), time.monotonic_ns(), thread_ticks(nav.pid)
            stop(nav)
            if nav.returncode != 0:
                raise SystemExit(f"bench/e2e.py: the daemon exited with {nav.returncode}")
            stop(sub, total)
            stop(emu)
        finally:
            reap(procs)
        emulated = json.loads((work / "sent.json").read_text())
        sent = {k: np.asarray(v, dtype=np.int64) for k, v in emulated["sent"].items()}
        rows = json.loads((work / "rows.json").read_text())
    if not rows:
        raise SystemExit("bench/e2e.py: no decision arrived")
    first_ns = min(r[2] for r in rows)
    trigger = "lms_left"
    sends = sent[trigger]
    latency, compute, wake, link, out = [], [], [], [], []
    in_window = [r for r in rows if t0 <= r[2] <= t1]
    unmatched = 0
    for arrived, recv_ns, stamp_ns, compute_ms, by, _status, _size in in_window:
        if by != trigger:
            continue
        i = int(np.searchsorted(sends, recv_ns, side="right")) - 1
        if i < 0 or recv_ns - sends[i] > 10_000_000:  # no scan of ours just before it: not matched
            unmatched += 1
            continue
        latency.append((arrived - sends[i]) / 1e6)
        compute.append(compute_ms)
        wake.append((stamp_ns - recv_ns) / 1e6)
        link.append((recv_ns - sends[i]) / 1e6)
        out.append((arrived - stamp_ns) / 1e6 - compute_ms)
    window_s = (t1 - t0) / 1e9
    expected = int(np.count_nonzero((sends >= t0) & (sends <= t1)))
    per_thread = {name: round((ticks - threads0.get(name, 0)) / TICKS / window_s * 100.0, 1)
                  for name, ticks in threads1.items()}
    busy = dict(sorted(((n, v) for n, v in per_thread.items() if v >= 0.5), key=lambda item: -item[1]))
    return {"seconds": round(window_s, 1), "decisions": len(in_window), "matched": len(latency),
            "unmatched": unmatched, "timer_cycles": sum(r[4] == "timer" for r in in_window),
            "degraded": sum(r[5] == "degraded" for r in in_window),
            "trigger_scans": expected, "decision_bytes": int(np.median([r[6] for r in rows])),
            "latency_ms_p50": pct(latency, 50), "latency_ms_p99": pct(latency, 99),
            "cycle_ms_p50": pct(compute, 50), "cycle_ms_p99": pct(compute, 99),
            "sent_to_read_ms_p50": pct(link, 50), "read_to_cycle_start_ms_p50": pct(wake, 50),
            "cycle_end_to_arrival_ms_p50": pct(out, 50),
            "sent_to_read_ms_p99": pct(link, 99), "read_to_cycle_start_ms_p99": pct(wake, 99),
            "cycle_end_to_arrival_ms_p99": pct(out, 99),
            "daemon_cpu_percent": round((cpu1 - cpu0) / TICKS / window_s * 100.0, 2),
            "start_to_first_decision_s": round((first_ns - spawned_ns) / 1e9, 3),
            "daemon_threads_cpu_percent": busy, "socketcand": emulated["socketcand"]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="10 s of measurement instead of 60")
    parser.add_argument("--seconds", type=float, default=None)
    parser.add_argument("--dashboard", action="store_true",
                        help="the subscriber takes every key (as a dashboard does), not only the decisions")
    parser.add_argument("--keys", default="decision", help=argparse.SUPPRESS)
    parser.add_argument("--role", choices=("emulators", "subscriber", "ping-publisher", "ping-subscriber"),
                        help=argparse.SUPPRESS)
    parser.add_argument("--config", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--endpoint", help=argparse.SUPPRESS)
    parser.add_argument("--size", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role == "emulators":
        asyncio.run(emulators(args.config, args.out))
        return 0
    if args.role == "subscriber":
        subscriber(args.config, args.out, args.seconds, args.keys)
        return 0
    if args.role == "ping-publisher":
        ping_publisher(args.endpoint, args.seconds, args.size)
        return 0
    if args.role == "ping-subscriber":
        ping_subscriber(args.endpoint, args.out, args.seconds)
        return 0
    seconds = args.seconds or (10.0 if args.quick else 60.0)
    calibration = calibration_s()
    load = os.getloadavg()[0]
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, load average {load:.2f}; "
          f"calibration: .ci/run's 1e7 pure-Python additions in {calibration:.2f} s (best of 3)")
    keys = "**" if args.dashboard else "decision"
    print(f"subscriber: {'every key (a dashboard)' if args.dashboard else 'decisions only'}")
    figures = coordinate(seconds, settle_s=3.0, keys=keys)
    figures["subscribed"] = keys
    figures.update(ping(min(seconds, 20.0), figures["decision_bytes"]))
    print(f"{figures['decisions']} decisions from {figures['trigger_scans']} trigger scans in {figures['seconds']} s "
          f"({figures['degraded']} degraded)")
    print(f"scan last byte sent -> decision at the subscriber: p50 {figures['latency_ms_p50']} ms, "
          f"p99 {figures['latency_ms_p99']} ms (goal p50 <= cycle p50 + 0.5 ms, p99 <= 3 ms)")
    print(f"the cycle's own compute time: p50 {figures['cycle_ms_p50']} ms, p99 {figures['cycle_ms_p99']} ms; "
          f"latency p50 - cycle p50 = {figures['latency_ms_p50'] - figures['cycle_ms_p50']:.3f} ms")
    print(f"  sent -> read {figures['sent_to_read_ms_p50']} ms, read -> cycle start "
          f"{figures['read_to_cycle_start_ms_p50']} ms, cycle end -> arrival {figures['cycle_end_to_arrival_ms_p50']} "
          f"ms (p50 each)")
    print(f"the floor: a bare Zenoh put -> callback of {figures['ping_payload_bytes']} bytes between two processes: "
          f"p50 {figures['ping_ms_p50']} ms, p99 {figures['ping_ms_p99']} ms")
    # What no change to the daemon can take away: the kernel's loopback hand-over and the daemon's wake-up for
    # the scan (sent -> read), and Zenoh's own put -> callback; the rest is the daemon's Python beyond its cycle.
    floor = figures["sent_to_read_ms_p50"] + figures["ping_ms_p50"]
    figures["floor_ms_p50"] = round(floor, 3)
    figures["beyond_floor_ms_p50"] = round(figures["latency_ms_p50"] - figures["cycle_ms_p50"] - floor, 3)
    print(f"floor of the path beyond the cycle: sent -> read + Zenoh put -> callback = {floor:.3f} ms (p50s); "
          f"the daemon's own work besides the cycle (decode, hand-over, decision message): "
          f"{figures['beyond_floor_ms_p50']:.3f} ms")
    print(f"daemon CPU {figures['daemon_cpu_percent']} % of one core (goal <= 15 %), its socketcand client "
          f"included; per thread: {figures['daemon_threads_cpu_percent']}")
    print(f"start to first decision, warm cache: {figures['start_to_first_decision_s']} s (goal <= 5 s)")
    print(figures["socketcand"])
    figures.update(calibration_1e7_additions_s=round(calibration, 3), load_average=round(load, 2),
                   load_average_after=round(os.getloadavg()[0], 2))
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
