"""Record a drive log from the emulated car, as `atlascar2 run --record` records the car: the sample log of
tests/data and the drives of bench/replay.py.

    .venv/bin/python tests/data/make_sample_log.py                       # tests/data/sample_drive.mcap, 8 s
    .venv/bin/python tests/data/make_sample_log.py -o drive.mcap --seconds 60 --stall-at -1

The emulated car (`sim.rig.EmulatedCar`: two LMS151 and an LD-MRS on loopback ray-casting the demo's road,
the i-MiEV ECU emulator on a private python-can `virtual` bus) and `NavDaemon` with a `RecordingTap` run in
this process on the system clock, exactly as `atlascar2 demo` runs them, for `--seconds` after the daemon is
ready; at `--stall-at` the LD-MRS stalls for `--stall-for` (degraded decisions, a `sensor_degraded`
warning). The configuration is config/loopback.yaml on free ports; the log records it.
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import socket
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
SAMPLE = ROOT / "tests" / "data" / "sample_drive.mcap"
_channels = itertools.count()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def drive_config(**recording: Any) -> Any:
    """config/loopback.yaml on free ports and a CAN channel of its own, with `recording` settings."""
    from daemon.core.config import load_config

    config = load_config(ROOT / "config" / "loopback.yaml")
    sensors = {name: s.model_copy(update={"port": _free_port()}) for name, s in config.sensors.items()}
    can = config.can.model_copy(update={"channel": f"drive-{next(_channels)}-{_free_port()}"})
    zenoh = config.zenoh.model_copy(update={"listen": (f"tcp/127.0.0.1:{_free_port()}",)})
    settings = config.recording.model_copy(update=recording)
    return config.model_copy(update={"sensors": sensors, "can": can, "zenoh": zenoh, "recording": settings})


async def record_drive(out: Path, seconds: float, *, stall_at_s: float | None = 3.0, stall_for_s: float = 1.0,
                       config: Any = None, ready_timeout_s: float = 120.0) -> dict[str, int]:
    """Record `seconds` of the emulated car through the daemon into `out`; returns the published counts."""
    from daemon.core.clock import SystemClock
    from daemon.service.daemon import NavDaemon
    from daemon.service.notify import Notifier
    from daemon.service.recording import RecordingTap
    from sim.rig import EmulatedCar, Scenario

    config = config or drive_config(fsync=False)
    clock = SystemClock()
    stall = stall_at_s is not None and stall_at_s >= 0
    rig = EmulatedCar(config, Scenario(faults=()), clock)
    counts: dict[str, int] = {}

    def count(key: str, _message: Any) -> None:
        counts[key] = counts.get(key, 0) + 1

    out.unlink(missing_ok=True)
    tap = RecordingTap(config, out, clock=clock, config_source="config/loopback.yaml (free ports)")
    daemon = NavDaemon(config, clock=clock, notifier=Notifier(None), recording=tap, on_output=count)
    await rig.start()
    task = asyncio.create_task(daemon.run())
    try:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + ready_timeout_s
        while not daemon.ready:
            if task.done():
                await task
            if loop.time() > deadline:
                raise TimeoutError(f"the daemon was not ready within {ready_timeout_s:g} s")
            await asyncio.sleep(0.02)
        go = clock.monotonic_ns()
        rig.go(go)
        begin = loop.time()
        while loop.time() < begin + seconds:
            if stall and stall_at_s is not None and loop.time() >= begin + stall_at_s:
                rig.stall("ldmrs", stall_for_s)
                stall = False
            await asyncio.sleep(0.01)
    finally:
        daemon.request_stop()
        await asyncio.wait_for(task, 10.0)
        await rig.stop()
    return counts


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(ROOT))
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("-o", "--output", type=Path, default=SAMPLE)
    parser.add_argument("--seconds", type=float, default=8.0)
    parser.add_argument("--stall-at", type=float, default=3.0, help="LD-MRS stall, s after ready (negative: none)")
    parser.add_argument("--stall-for", type=float, default=1.0)
    args = parser.parse_args(argv)
    counts = asyncio.run(record_drive(args.output, args.seconds, stall_at_s=args.stall_at,
                                      stall_for_s=args.stall_for))
    size = args.output.stat().st_size
    print(f"{args.output}: {size / 1e6:.2f} MB, published {counts}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
