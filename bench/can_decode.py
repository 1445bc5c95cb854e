"""Benchmark: decoding the i-MiEV bus at its full rate through the daemon's decode path.

The real capture (../shared/data/can/imiev_parked_candump.log, 54,212 frames in 33.4 s, 52 ids) is loaded
into memory, then replayed as fast as possible through `BroadcastListener.on_message_received` (stamp, DBC
decode, 0x236 counter/CRC check, vehicle-state update) with a state snapshot every 20 ms of bus time, as the
daemon runs it. Figures: CPU seconds per second of bus time (must stay under 5 % of one core) for every frame
(an adapter without receive filters) and for the frames the kernel filters let through (SocketCAN on the car),
against a straightforward baseline in the same run: `cantools` `Database.decode_message` per frame. The daemon
path runs once more without the decoder's memo (`BroadcastDecoder(db, memo_per_id=0)`: every frame decoded by
cantools) for the memo's own ratio.

Without the capture (a user's clone) the bus is synthesised by the ECU emulator plus filler ids at the same
frame rate, and the JSON line says `"source": "synthetic"`.

    .venv/bin/python bench/can_decode.py [--quick]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import platform
import random
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import can  # noqa: E402
from machine import calibration_s  # noqa: E402  # bench/machine.py

from daemon.core.clock import NS_PER_S  # noqa: E402
from daemon.core.config.schema import Freshness, Vehicle  # noqa: E402
from drivers.obd2.broadcast import MEMO_PER_ID, BroadcastDecoder  # noqa: E402
from drivers.obd2.bus import receive_filters  # noqa: E402
from drivers.obd2.dbc import load_dbc  # noqa: E402
from drivers.obd2.driver import BroadcastListener  # noqa: E402
from drivers.obd2.state import VehicleStateTracker  # noqa: E402

CAPTURE = ROOT.parent / "shared" / "data" / "can" / "imiev_parked_candump.log"

SNAPSHOT_PERIOD_NS = 20_000_000
LIMIT_PCT = 5.0


class FrameClock:
    """The clock reads the current frame's bus time, as SystemClock would have read it on arrival."""

    def __init__(self) -> None:
        self.now_ns = 0

    def monotonic_ns(self) -> int:
        return self.now_ns

    def wall_ns(self) -> int:
        return self.now_ns

    async def sleep(self, seconds: float) -> None:  # pragma: no cover - not used here
        raise NotImplementedError


def load_frames(quick: bool) -> tuple[list[can.Message], str]:
    if CAPTURE.is_file():
        from drivers.obd2.logs import read_log
        return list(read_log(CAPTURE)), "capture"
    print(f"real capture not available ({CAPTURE}); synthesising the bus with the emulator", file=sys.stderr)
    from drivers.obd2.emulator import ImievBroadcaster
    from drivers.obd2.motion import SimulatedMotion
    db = load_dbc()
    broadcaster = ImievBroadcaster(db, SimulatedMotion())
    rng = random.Random(4)
    frames: list[can.Message] = []
    duration_ns = (10 if quick else 33) * NS_PER_S
    for t_ns in range(0, duration_ns, 1_000_000):
        frames.extend(broadcaster.due(t_ns))
        for _ in range(2 if rng.random() < 0.265 else 1):  # filler ids to ~1,620 frames/s, like the car
            frames.append(can.Message(arbitration_id=rng.choice((0x101, 0x119, 0x149, 0x285, 0x288, 0x373, 0x6E1)),
                                      is_extended_id=False, data=rng.randbytes(8), timestamp=t_ns / NS_PER_S))
    return frames, "synthetic"


def daemon_path(frames: list[can.Message], db, memo_per_id: int = MEMO_PER_ID) -> tuple[float, int]:  # type: ignore[no-untyped-def]
    clock = FrameClock()
    tracker = VehicleStateTracker(Vehicle(), Freshness())
    listener = BroadcastListener(BroadcastDecoder(db, memo_per_id=memo_per_id), tracker, clock)
    t0 = frames[0].timestamp
    next_snapshot = 0
    snapshots = 0
    start = time.process_time()
    for msg in frames:
        now_ns = int((msg.timestamp - t0) * NS_PER_S)
        clock.now_ns = now_ns
        listener.on_message_received(msg)
        if now_ns >= next_snapshot:
            tracker.snapshot(now_ns)
            snapshots += 1
            next_snapshot = now_ns + SNAPSHOT_PERIOD_NS
    cpu = time.process_time() - start
    errors = listener.decoder.health.total_errors + listener.bad_frames
    return cpu, errors


def baseline(frames: list[can.Message], db) -> float:  # type: ignore[no-untyped-def]
    start = time.process_time()
    for msg in frames:
        with contextlib.suppress(KeyError):
            db.decode_message(msg.arbitration_id, msg.data)
    return time.process_time() - start


def kernel_filtered(frames: list[can.Message], db) -> list[can.Message]:  # type: ignore[no-untyped-def]
    """The frames SocketCAN would deliver with the driver's receive filters."""
    filters = receive_filters(BroadcastDecoder(db).frame_ids, obd=True)
    return [m for m in frames if any((m.arbitration_id & f["can_mask"]) == (f["can_id"] & f["can_mask"])
                                     for f in filters)]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="one repetition (and a shorter synthetic bus)")
    args = parser.parse_args()
    calibration = calibration_s()
    frames, source = load_frames(args.quick)
    db = load_dbc()
    bus_s = frames[-1].timestamp - frames[0].timestamp
    filtered = kernel_filtered(frames, db)
    repeats = 1 if args.quick else 5
    all_cpu, filt_cpu, base_cpu, plain_cpu = [], [], [], []
    errors = 0
    for _ in range(repeats):
        cpu, errors = daemon_path(frames, db)
        all_cpu.append(cpu)
        filt_cpu.append(daemon_path(filtered, db)[0])
        plain_cpu.append(daemon_path(frames, db, memo_per_id=0)[0])
        base_cpu.append(baseline(frames, db))
    cpu_all, cpu_filt, cpu_base, cpu_plain = min(all_cpu), min(filt_cpu), min(base_cpu), min(plain_cpu)
    n = len(frames)
    figures = {
        "bench": "can_decode",
        "source": source,
        "frames": n,
        "frames_filtered": len(filtered),
        "bus_s": round(bus_s, 3),
        "bus_frames_per_s": round(n / bus_s, 1),
        "decode_us_per_frame": round(cpu_all / n * 1e6, 3),
        "replay_frames_per_s": round(n / cpu_all, 0),
        "speedup_vs_real_time": round(bus_s / cpu_all, 1),
        "cpu_pct_one_core_all_frames": round(cpu_all / bus_s * 100.0, 3),
        "cpu_pct_one_core_kernel_filtered": round(cpu_filt / bus_s * 100.0, 3),
        "baseline_us_per_frame": round(cpu_base / n * 1e6, 3),
        "baseline_cpu_pct_one_core": round(cpu_base / bus_s * 100.0, 3),
        "ratio_vs_baseline": round(cpu_all / cpu_base, 3),
        "without_memo_us_per_frame": round(cpu_plain / n * 1e6, 3),
        "ratio_vs_without_memo": round(cpu_all / cpu_plain, 3),
        "decode_errors": errors,
        "repeats": repeats,
        "spread_pct": (round(statistics.pstdev(all_cpu) / statistics.fmean(all_cpu) * 100.0, 1)
                       if repeats > 1 else 0.0),
        "limit_pct": LIMIT_PCT,
        "within_limit": cpu_all / bus_s * 100.0 < LIMIT_PCT,
        "calibration_1e7_s": round(calibration, 3),
    }
    print(f"machine: {platform.machine()}, Python {platform.python_version()}; calibration: 1e7 additions in "
          f"{calibration:.2f} s")
    print(f"source {source}: {n} frames in {bus_s:.1f} s of bus time ({n / bus_s:.0f} frames/s), "
          f"{len(filtered)} pass the kernel filters")
    print(f"daemon decode path, every frame:   {figures['decode_us_per_frame']:.2f} us/frame, "
          f"{figures['cpu_pct_one_core_all_frames']:.2f} % of one core at real time "
          f"({figures['speedup_vs_real_time']:.0f}x faster than real time)")
    print(f"daemon decode path, kernel-filtered: {figures['cpu_pct_one_core_kernel_filtered']:.2f} % of one core")
    print(f"baseline (cantools decode_message per frame): {figures['baseline_us_per_frame']:.2f} us/frame, "
          f"{figures['baseline_cpu_pct_one_core']:.2f} % of one core; ratio {figures['ratio_vs_baseline']:.2f}")
    print(f"daemon decode path without the memo: {figures['without_memo_us_per_frame']:.2f} us/frame; "
          f"ratio with/without {figures['ratio_vs_without_memo']:.2f}")
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
