"""Benchmark: what recording costs the daemon's event loop, background `Recorder` against writing in the loop.

An asyncio loop replays a drive's traffic in real time, in 2 ms ticks: two LMS151 streams (50 Hz, 1,191-byte
CoLa-B telegrams), an LD-MRS (12.5 Hz, 7.4 kB scans), the i-MiEV bus (1,625 frames/s) and a decision on
`atlascar2/decision` at 50 Hz. Each tick hands that tick's messages to the recording, and the benchmark times
the calls (how long the loop is held) and how late each tick wakes (what the rest of the loop would feel).
Three runs in one process: no recording (the floor), the `Recorder` (queue + writer thread, chunks closed each
second, zstd, fsync), and the straightforward baseline: `DriveLogWriter` called in the loop, which compresses,
writes and fsyncs each chunk there.

    .venv/bin/python bench/recorder.py [--quick]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import can  # noqa: E402
import numpy as np  # noqa: E402
from machine import calibration_s  # noqa: E402  # bench/machine.py

from daemon.recording.format import LidarChannel  # noqa: E402
from daemon.recording.recorder import Recorder  # noqa: E402
from daemon.recording.writer import DriveLogWriter  # noqa: E402

TICK_S = 0.002
STREAMS = [("lms_left", 0.02, 1191), ("lms_right", 0.02, 1191), ("ldmrs", 0.08, 7444)]
CAN_PERIOD_S = 1 / 1625
DECISION_PERIOD_S = 0.02


async def _run(seconds: float, record: Callable[[str, object, int], None] | None) -> dict[str, float]:
    rng = np.random.default_rng(1)
    # Ranges vary from scan to scan: 64 different telegrams per sensor, 16-bit values of a few metres.
    payloads = {name: [(rng.normal(4000, 800, size // 2).clip(0, 65535).astype(">u2")).tobytes()
                       for _ in range(64)] for name, _, size in STREAMS}
    frame = can.Message(arbitration_id=0x236, data=bytes(8), is_extended_id=False)
    due = {name: 0.0 for name, _, _ in STREAMS}
    next_can = next_decision = 0.0
    calls: list[float] = []
    late: list[float] = []
    loop = asyncio.get_running_loop()
    start = loop.time()
    tick = 0
    messages = 0
    while (now := loop.time() - start) < seconds:
        t_ns = time.monotonic_ns()
        batch: list[tuple[str, object]] = []
        for name, period, _ in STREAMS:
            while due[name] <= now:
                batch.append((name, payloads[name][tick % 64]))
                due[name] += period
        while next_can <= now:
            batch.append(("can0", frame))
            next_can += CAN_PERIOD_S
        while next_decision <= now:
            batch.append(("atlascar2/decision", b'{"steer":0.01,"speed":3.2}'))
            next_decision += DECISION_PERIOD_S
        began = time.perf_counter()
        if record is not None:
            for key, value in batch:
                record(key, value, t_ns)
        calls.append(time.perf_counter() - began)
        messages += len(batch)
        tick += 1
        target = start + tick * TICK_S
        await asyncio.sleep(max(0.0, target - loop.time()))
        late.append(max(0.0, loop.time() - target))
    calls_ms = np.array(calls) * 1e3
    late_ms = np.array(late) * 1e3
    return {"ticks": tick, "messages": messages,
            "call_p50_ms": float(np.percentile(calls_ms, 50)), "call_p99_ms": float(np.percentile(calls_ms, 99)),
            "call_max_ms": float(calls_ms.max()), "late_p99_ms": float(np.percentile(late_ms, 99)),
            "late_max_ms": float(late_ms.max())}


def _dispatch(lidar: Callable[..., object], can_frame: Callable[..., object],
              json_key: Callable[..., object]) -> Callable[[str, object, int], None]:
    def record(key: str, value: object, t_ns: int) -> None:
        if key == "can0":
            can_frame("can0", value, t_ns)
        elif key.startswith("atlascar2/"):
            json_key(key, value, t_ns)
        else:
            lidar(key, value, t_ns)
    return record


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="3 s per run instead of 10")
    seconds = 3.0 if parser.parse_args().quick else 10.0
    lidars = [LidarChannel(name, "ldmrs" if name == "ldmrs" else "cola-b") for name, _, _ in STREAMS]
    calibration = calibration_s()
    with tempfile.TemporaryDirectory() as tmp:
        floor = asyncio.run(_run(seconds, None))

        recorder = Recorder(Path(tmp) / "background.mcap", lidars=lidars, fsync=True)
        recorder.start()
        background = asyncio.run(_run(seconds, _dispatch(recorder.record_lidar, recorder.record_can,
                                                         recorder.record_json)))
        status = recorder.close()
        assert status.error is None and status.dropped == 0, status.describe()

        writer = DriveLogWriter(Path(tmp) / "in_loop.mcap", lidars=lidars, fsync=True)
        in_loop = asyncio.run(_run(seconds, _dispatch(writer.write_lidar, writer.write_can, writer.write_json)))
        writer.close()
        size_mb = (Path(tmp) / "background.mcap").stat().st_size / 1e6

    rate = background["messages"] / seconds
    print(f"machine: calibration: .ci/run's 1e7 pure-Python additions in {calibration:.2f} s (0.85 s nominal); "
          f"{seconds:.0f} s per run, "
          f"{rate:.0f} messages/s, {size_mb / seconds:.2f} MB/s recorded (zstd)")
    for name, r in (("no recording", floor), ("Recorder (background thread)", background),
                    ("baseline: DriveLogWriter in the loop", in_loop)):
        print(f"{name:<38} calls per 2 ms tick p50 {r['call_p50_ms']:.3f} ms, p99 {r['call_p99_ms']:.3f} ms, "
              f"max {r['call_max_ms']:.2f} ms; tick lateness p99 {r['late_p99_ms']:.2f} ms, max "
              f"{r['late_max_ms']:.2f} ms")
    ratio_max = in_loop["call_max_ms"] / background["call_max_ms"]
    ratio_p99 = in_loop["call_p99_ms"] / background["call_p99_ms"]
    print(f"the baseline holds the loop {ratio_max:.0f}x longer at worst and {ratio_p99:.1f}x at p99 "
          "(each chunk compressed, written and fsync'd in the loop)")
    print(json.dumps({"seconds_per_run": seconds, "messages_per_s": round(rate), "recorded_mb_per_s":
                      round(size_mb / seconds, 3), "calibration_1e7_s": round(calibration, 3),
                      "recorder": background, "in_loop_baseline": in_loop, "no_recording": floor,
                      "max_call_ratio": round(ratio_max, 1), "p99_call_ratio": round(ratio_p99, 2)}))


if __name__ == "__main__":
    main()
