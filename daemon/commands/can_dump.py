"""`atlascar2 can-dump`: the decoded vehicle state, live from the bus or offline from a CAN log.

    atlascar2 can-dump --config config/atlascar2.yaml            # live view, for checking the car's wiring
    atlascar2 can-dump --config config/atlascar2.yaml --record drive.blf
    atlascar2 can-dump --log drive.log --json                     # JSON lines, then a summary line
    atlascar2 can-dump --list-pids
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from daemon.core.limits import number_arg


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "can-dump", help="decoded vehicle state from the CAN bus (live) or from a CAN log (offline)",
        description="Live (--config): open the configured bus (sends only OBD-II requests, nothing with "
                    "listen_only) and show speed, steering-wheel and road-wheel angle, gear, their sources and "
                    "ages, OBD-II status, counter/CRC errors and the raw values used for calibration. Offline "
                    "(--log): decode a CAN log (.log .asc .blf .csv .trc) with the log's timestamps.")
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--log", metavar="FILE", help="decode this CAN log offline")
    source.add_argument("--list-pids", action="store_true", help="list the standard PIDs that can be polled")
    parser.add_argument("--config", metavar="FILE",
                        help="configuration (bus, DBC, steering ratio, freshness); required for the live view")
    parser.add_argument("--dbc", metavar="FILE", help="DBC file (default: the configuration's, else config/imiev.dbc)")
    parser.add_argument("--json", action="store_true", help="JSON lines instead of text")
    parser.add_argument("--every", type=number_arg(0.001, 3600.0), default=0.1, metavar="S",
                        help="print the state every S seconds (of log time offline; default 0.1)")
    parser.add_argument("--duration", type=number_arg(0.0, 1e6), default=None, metavar="S",
                        help="live: stop after S seconds")
    parser.add_argument("--record", metavar="FILE", help="live: also record the received frames to FILE")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.list_pids:
        return _list_pids(args)
    if args.every <= 0:
        print("can-dump: --every must be positive", file=sys.stderr)
        return 2
    from daemon.core.config import load_config
    from daemon.core.config.schema import AppConfig
    from daemon.core.errors import ConfigError

    try:
        config = load_config(args.config) if args.config else AppConfig()
    except ConfigError as exc:
        print(exc, file=sys.stderr)
        return 2
    if args.log:
        return _offline(args, config)
    if not args.config:
        print("can-dump: the live view needs --config FILE (or use --log FILE)", file=sys.stderr)
        return 2
    import asyncio
    return asyncio.run(_live(args, config))


# ------------------------------------------------------------------------------------------------ helpers
def _deg(rad: float | None) -> float | None:
    return None if rad is None else round(math.degrees(rad), 3)


def _load_db(args: argparse.Namespace, config: Any) -> Any:
    from drivers.obd2.dbc import load_dbc
    if args.dbc:
        return load_dbc(args.dbc)
    return load_dbc(config.can.dbc if args.config else None)


def state_record(state: Any) -> dict[str, object]:
    """One JSON line of the vehicle state (SI values, plus degrees for humans)."""
    record: dict[str, object] = {
        "speed_mps": None if state.speed.value is None else round(state.speed.value, 4),
        "speed_source": state.speed.source.value if state.speed.source else None,
        "speed_age_s": _age(state.speed.age_s),
        "steering_wheel_angle_deg": _deg(state.steering_wheel_angle.value),
        "road_wheel_angle_deg": _deg(state.road_wheel_angle.value),
        "steering_wheel_angle_rad": state.steering_wheel_angle.value,
        "road_wheel_angle_rad": state.road_wheel_angle.value,
        "steering_source": state.steering_wheel_angle.source.value if state.steering_wheel_angle.source else None,
        "steering_age_s": _age(state.steering_wheel_angle.age_s),
        "gear": state.gear.value.value if state.gear.value is not None else None,
        "gear_source": state.gear.source.value if state.gear.source else None,
        "gear_age_s": _age(state.gear.age_s),
    }
    reasons = {name: reading.reason for name, reading in
               (("speed", state.speed), ("steering", state.steering_wheel_angle), ("gear", state.gear))
               if reading.reason}
    if reasons:
        record["unavailable"] = reasons
    return record


def _age(age: float | None) -> float | None:
    return None if age is None else round(age, 4)


def _counter_errors(health: Any) -> dict[str, int]:
    return {"crc": health.crc_errors, "repeated": health.counter_repeated, "skipped": health.counter_skipped,
            "length": sum(health.length_errors.values())}


def _text_line(t_s: float, state: Any, health: Any, obd: str | None = None) -> str:
    rec = state_record(state)
    speed = "-" if rec["speed_mps"] is None else f"{rec['speed_mps']:.2f} m/s ({rec['speed_source']})"
    wheel = "-" if rec["steering_wheel_angle_deg"] is None else f"{rec['steering_wheel_angle_deg']:+.1f} deg"
    road = "-" if rec["road_wheel_angle_deg"] is None else f"{rec['road_wheel_angle_deg']:+.2f} deg"
    errors = _counter_errors(health)
    raw = state.raw
    parts = [f"t={t_s:8.3f}s", f"speed {speed}", f"steering-wheel {wheel}", f"road-wheel {road}",
             f"gear {rec['gear'] or '-'}",
             f"raw[sw {raw.steering_wheel_deg} deg, ctr {raw.steering_counter}, fine {raw.speed_fine_kmh} km/h, "
             f"coarse {raw.speed_coarse_kmh} km/h, obd {raw.speed_obd_kmh} km/h, odo {raw.odometer_km} km, "
             f"gear 0x{(raw.gear_code if raw.gear_code is not None else 0):02X}]",
             f"crc/rep/skip {errors['crc']}/{errors['repeated']}/{errors['skipped']}"]
    if obd:
        parts.append(f"obd {obd}")
    unavailable = rec.get("unavailable")
    for name, reason in (unavailable.items() if isinstance(unavailable, dict) else ()):
        parts.append(f"[{name}: {reason}]")
    return "  ".join(parts)


# ------------------------------------------------------------------------------------------------ offline
def _offline(args: argparse.Namespace, config: Any) -> int:
    from drivers.obd2.errors import CanDriverError

    try:
        db = _load_db(args, config)
    except CanDriverError as exc:
        print(f"can-dump: {exc}", file=sys.stderr)
        return 2
    out = sys.stdout
    replay, error = dump_log(args.log, db, config, args.every, args.json, out)
    if error is not None:
        print(f"can-dump: {error}", file=sys.stderr)
    summary = summarize(replay, db, error)
    if args.json:
        out.write(json.dumps({"summary": summary}) + "\n")
    else:
        _print_summary(out, summary)
    return 1 if error and replay.frames == 0 else 0


def dump_log(path: str, db: Any, config: Any, every: float, as_json: bool, out: Any) -> tuple[Any, str | None]:
    """Decode the CAN log at `path`, writing the state every `every` s of log time to `out`; (the replay, the
    error that stopped it early or None)."""
    from drivers.obd2.errors import CanDriverError
    from drivers.obd2.logs import read_log
    from drivers.obd2.replay import LogDecoder

    replay = LogDecoder(db, config.vehicle, config.freshness)
    next_t = None
    try:
        for msg in read_log(path):
            replay.feed(msg)
            t = replay.log_time_s
            if next_t is None:
                next_t = every
            if t - next_t > max(GAP_S, GAP_LINES * every):
                # A long silence (or a jump in the log's time): one line at its start and one note, not a line per
                # interval (a jump of 1e8 s would be a billion lines).
                _emit_offline(out, as_json, replay, next_t)
                _emit_gap(out, as_json, next_t, t)
                next_t += math.floor((t - next_t) / every) * every
            while t >= next_t:
                _emit_offline(out, as_json, replay, next_t)
                next_t += every
    except CanDriverError as exc:
        return replay, str(exc)
    return replay, None


GAP_LINES = 10
GAP_S = 1.0
"""Offline: a silence longer than GAP_LINES `--every` intervals, and than GAP_S, is one line and one note."""


def _emit_gap(out: Any, as_json: bool, from_s: float, to_s: float) -> None:
    if as_json:
        out.write(json.dumps({"gap": {"from_t_s": round(from_s, 6), "to_t_s": round(to_s, 6)}}) + "\n")
    else:
        out.write(f"... no frames from t={from_s:.3f}s to t={to_s:.3f}s ({to_s - from_s:.3f} s)\n")


def _emit_offline(out: Any, as_json: bool, replay: Any, t_rel: float) -> None:
    state = replay.snapshot()
    health = replay.decoder.health
    if as_json:
        record = {"t_s": round(t_rel, 6), "time": round((replay.first_s or 0.0) + t_rel, 6)}
        record.update(state_record(state))
        record["counter_errors"] = _counter_errors(health)
        out.write(json.dumps(record) + "\n")
    else:
        out.write(_text_line(t_rel, state, health) + "\n")


def summarize(replay: Any, db: Any, error: str | None) -> dict[str, object]:
    """The summary line's content: frames, duration, per-id periods, health, the error that stopped it."""
    from drivers.obd2.dbc import signal_confirmation

    by_id = {m.frame_id: m for m in db.messages}
    ids: dict[str, object] = {}
    for frame_id in replay.periods.ids():
        entry = replay.periods.summary(frame_id).as_dict()
        message = by_id.get(frame_id)
        if message is not None:
            entry["name"] = message.name
            entry["dbc_period_ms"] = message.cycle_time
        ids[f"0x{frame_id:03X}"] = entry
    state = replay.snapshot()
    return {
        "frames": replay.frames, "duration_s": round(replay.log_time_s, 6), "ids": ids,
        "broadcast": replay.decoder.health.as_dict(), "bad_frames": replay.listener.bad_frames,
        "last_frame_error": replay.listener.last_error, "obd_frame_errors": replay.obd_errors,
        "out_of_order": replay.time_went_back, "bad_timestamps": replay.bad_timestamps,
        "odometer_km": state.raw.odometer_km,
        "signal_confirmation": signal_confirmation(db), "error": error,
    }


def _print_summary(out: Any, summary: dict[str, Any]) -> None:
    out.write(f"\n{summary['frames']} frames in {summary['duration_s']:.3f} s, odometer {summary['odometer_km']} km\n")
    out.write(f"{'id':>6} {'name':<24} {'count':>7} {'median ms':>10} {'min ms':>8} {'max ms':>8} {'dbc ms':>7}\n")
    for frame_id, entry in summary["ids"].items():
        def f(v: Any) -> str:
            return "-" if v is None else f"{v:.1f}"
        out.write(f"{frame_id:>6} {entry.get('name', ''):<24} {entry['count']:>7} {f(entry['median_period_ms']):>10} "
                  f"{f(entry['min_period_ms']):>8} {f(entry['max_period_ms']):>8} "
                  f"{entry.get('dbc_period_ms') or '':>7}\n")
    b = summary["broadcast"]
    out.write(f"0x236 CRC errors {b['crc_errors']}, counter repeated {b['counter_repeated']}, skipped "
              f"{b['counter_skipped']}; length errors {b['length_errors'] or 0}; bad frames {summary['bad_frames']}\n")
    if summary.get("error"):
        out.write(f"stopped early: {summary['error']}\n")


# --------------------------------------------------------------------------------------------------- live
async def _live(args: argparse.Namespace, config: Any) -> int:
    import asyncio

    from daemon.core.clock import SystemClock
    from drivers.obd2.driver import CanDriver
    from drivers.obd2.errors import CanDriverError
    from drivers.obd2.logs import LogRecorder

    clock = SystemClock()
    try:
        driver = CanDriver(config.can, config.vehicle, config.freshness, clock=clock,
                           dbc_path=args.dbc or config.can.dbc)
        await driver.start()
    except CanDriverError as exc:
        print(f"can-dump: {exc}", file=sys.stderr)
        return 2
    recorder = None
    if args.record:
        recorder = LogRecorder(args.record)
        assert driver.notifier is not None
        driver.notifier.add_listener(recorder)
    start = clock.monotonic_ns()
    tty = sys.stdout.isatty() and not args.json
    try:
        while True:
            await asyncio.sleep(args.every)
            t = (clock.monotonic_ns() - start) / 1e9
            state = driver.state()
            status = driver.status()
            if args.json:
                record: dict[str, object] = {"t_s": round(t, 3)}
                record.update(state_record(state))
                record["raw"] = {k: getattr(state.raw, k) for k in state.raw.__slots__}
                record["counter_errors"] = _counter_errors(status.broadcast)
                record["obd"] = status.obd.as_dict()
                record["sent"] = status.sent
                record["refused"] = status.refused
                sys.stdout.write(json.dumps(record) + "\n")
            else:
                line = _text_line(t, state, status.broadcast, status.obd.state.value)
                sys.stdout.write(("\r\x1b[2K" + line) if tty else line + "\n")
            sys.stdout.flush()
            if args.duration is not None and t >= args.duration:
                break
    except (KeyboardInterrupt, asyncio.CancelledError):
        pass
    finally:
        await driver.stop()
        if recorder is not None:
            recorder.stop()
        if tty:
            sys.stdout.write("\n")
    return 0


def _list_pids(args: argparse.Namespace) -> int:
    from drivers.obd2.pids import all_pids

    rows = [p for p in all_pids() if not p.name.startswith("pids_supported")]
    if args.json:
        for p in rows:
            sys.stdout.write(json.dumps({"pid": f"0x{p.number:02X}", "name": p.name, "bytes": p.length,
                                         "unit": p.unit, "description": p.description}) + "\n")
    else:
        for p in rows:
            sys.stdout.write(f"0x{p.number:02X}  {p.name:<30} {p.unit:<6} {p.description}\n")
    return 0
