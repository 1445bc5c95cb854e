"""Benchmark: fast deterministic replay of a drive log, against the drive's own duration (real time).

The drive is recorded first, live, from the emulated car through the daemon's recording tap, exactly as
`atlascar2 run --record` records the car (tests/data/make_sample_log.py: two LMS151 at 50 Hz, the LD-MRS at
12.5 Hz with a 1 s stall, the i-MiEV bus, the daemon's decisions), 60 s by default; or `--log FILE` replays a
log you have. Then in one process:

1. the replay (`FastReplay`, what `atlascar2 replay --fast` runs), best of three, with the check that the
   three runs published the same bytes; its speed is the drive's duration over the replay's time;
2. where that time goes, in a fourth run: the planning cycles (`Navigator.cycle`, timed around each call),
   the lidar decode (each recorded read into its client, less the cycles its scans ran), the CAN receive path,
   and the rest (reading the log, timers, health, JSON);
3. reading the log's inputs alone, with the drive-log reader and with the straightforward baseline: mcap's
   own chunk reader (`breakup_chunk`, its messages then put in the reader's rows) under the same merge.

    .venv/bin/python bench/replay.py             # records 60 s first (about 70 s)
    .venv/bin/python bench/replay.py --quick     # 10 s
    .venv/bin/python bench/replay.py --log drive.mcap

Ends with one JSON line of the figures; the machine's speed beside them is a pure-Python loop of 1e7
additions.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "data"))

from machine import calibration_s  # noqa: E402  # bench/machine.py

TARGET_X = 50.0


def _replay(log: Any, config: Any) -> tuple[float, Any]:
    from daemon.replay.fast import FastReplay

    start = time.perf_counter()
    result = FastReplay(log, config).run()
    return time.perf_counter() - start, result


def _breakdown(log: Any, config: Any) -> dict[str, float]:
    """One more replay with the cycles, the lidar reads and the CAN frames timed where they are handled."""
    from daemon.replay import fast

    spent = {"cycles": 0.0, "lidar": 0.0, "can": 0.0}
    replay = fast.FastReplay(log, config)
    original_run = replay.run

    def timed(name: str, function: Any) -> Any:
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            start = time.perf_counter()
            try:
                return function(*args, **kwargs)
            finally:
                spent[name] += time.perf_counter() - start
        return wrapper

    original_links = replay._links

    def links() -> Any:
        made = original_links()
        for link in made.values():
            link.receive = timed("lidar", link.receive)  # type: ignore[method-assign]
        return made

    replay._links = links  # type: ignore[method-assign]
    original_vehicle = fast._RecordedVehicle.receive
    fast._RecordedVehicle.receive = timed("can", original_vehicle)  # type: ignore[method-assign]
    original_cycle = fast.Navigator.cycle
    fast.Navigator.cycle = timed("cycles", original_cycle)  # type: ignore[method-assign]
    try:
        start = time.perf_counter()
        original_run()
        total = time.perf_counter() - start
    finally:
        fast._RecordedVehicle.receive = original_vehicle  # type: ignore[method-assign]
        fast.Navigator.cycle = original_cycle  # type: ignore[method-assign]
    lidar_alone = spent["lidar"] - spent["cycles"]  # trigger scans run their cycle inside their delivery
    return {"total": total, "cycles": spent["cycles"], "lidar_decode": lidar_alone, "can": spent["can"],
            "rest": total - spent["cycles"] - lidar_alone - spent["can"]}


def _read(log: Any, topics: list[str]) -> tuple[float, int]:
    start = time.perf_counter()
    count = sum(1 for _ in log.messages(topics=topics))
    return time.perf_counter() - start, count


def _read_baseline(log: Any, topics: list[str]) -> tuple[float, int]:
    """The same merge, each chunk broken up by mcap's own `breakup_chunk`."""
    from mcap.stream_reader import breakup_chunk

    from daemon.recording import reader

    original = reader._chunk_messages
    reader._chunk_messages = lambda chunk: reader._as_rows(breakup_chunk(chunk, validate_crc=True))
    try:
        return _read(log, topics)
    finally:
        reader._chunk_messages = original


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="record 10 s instead of 60 s")
    parser.add_argument("--log", type=Path, help="replay this drive log instead of recording one")
    args = parser.parse_args()

    from daemon.core import jit
    from daemon.recording.reader import DriveLog
    from daemon.replay.config import replay_config

    jit.configure_cache_dir(None)
    calibration = calibration_s()
    with tempfile.TemporaryDirectory(prefix="atlascar2-bench-replay-") as tmp:
        path = args.log
        if path is None:
            from make_sample_log import record_drive

            seconds = 10.0 if args.quick else 60.0
            path = Path(tmp) / "drive.mcap"
            print(f"recording {seconds:.0f} s of the emulated car through the daemon ...", file=sys.stderr)
            asyncio.run(record_drive(path, seconds, stall_at_s=seconds / 3, stall_for_s=1.0))
        log = DriveLog.open(path)
        if log.config_yaml is None:
            print(f"{path}: no configuration recorded", file=sys.stderr)
            return 2
        config, notes = replay_config(log, None, [])  # a log from another machine: its DBC found here by name
        for note in notes:
            print(f"{path}: {note}", file=sys.stderr)
        assert log.start_ns is not None and log.end_ns is not None
        drive_s = (log.end_ns - log.start_ns) / 1e9
        size_mb = sum(f.path.stat().st_size for f in log.files) / 1e6
        _replay(log, config)  # numba kernels loaded, coverage of every sensor subset built, files cached
        runs = [_replay(log, config) for _ in range(3)]
        best = min(t for t, _ in runs)
        identical = all(r.outputs == runs[0][1].outputs for _, r in runs)
        result = runs[0][1]
        parts = _breakdown(log, config)
        topics = [info.topic for info in log.channels().values() if info.kind in ("lidar", "can")]
        read_s, messages = _read(log, topics)
        baseline_s, baseline_messages = _read_baseline(log, topics)
        assert baseline_messages == messages
    speed = drive_s / best
    per_s = {name: value / drive_s * 1e3 for name, value in parts.items()}
    print(f"machine: {platform.machine()}, Python {platform.python_version()}; calibration: 1e7 additions in "
          f"{calibration:.2f} s")
    print(f"drive: {drive_s:.1f} s, {size_mb:.1f} MB, {messages} input messages; {result.cycles} cycles, "
          f"{result.decisions} decisions, {result.can_frames} CAN frames")
    print(f"fast replay: best of 3 {best:.3f} s (runs {', '.join(f'{t:.3f}' for t, _ in runs)}) = "
          f"{speed:.1f} x real time (target {TARGET_X:.0f} x: {'met' if speed >= TARGET_X else 'missed'}); "
          f"outputs of the three runs {'identical' if identical else 'DIFFERENT'}")
    print("per second of drive: " + ", ".join(f"{name} {value:.1f} ms" for name, value in per_s.items()))
    print(f"cycles: {parts['cycles'] / max(result.cycles, 1) * 1e3:.3f} ms each; reading the inputs: {read_s:.3f} s "
          f"with the drive-log reader, {baseline_s:.3f} s with mcap's breakup_chunk "
          f"({baseline_s / read_s:.1f} x)")
    print(json.dumps({
        "drive_s": round(drive_s, 2), "replay_s": round(best, 4), "x_real_time": round(speed, 1),
        "target_x": TARGET_X, "identical_outputs": identical, "cycles": result.cycles,
        "decisions": result.decisions, "input_messages": messages,
        "ms_per_drive_s": {name: round(value, 2) for name, value in per_s.items()},
        "cycle_ms": round(parts["cycles"] / max(result.cycles, 1) * 1e3, 4),
        "read_s": round(read_s, 4), "read_baseline_s": round(baseline_s, 4),
        "read_speedup": round(baseline_s / read_s, 2), "calibration_1e7_s": round(calibration, 3)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
