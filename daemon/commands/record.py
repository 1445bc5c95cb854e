"""`atlascar2 record -o drive.mcap --config FILE`: the car's inputs into a drive log, without planning
(docs/recording.md)."""

from __future__ import annotations

import argparse
import sys


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "record", help="record the lidars and the CAN bus into a drive log (no planning, nothing published)",
        description="Connect to every enabled lidar of the configuration (with the start-up exchange the daemon "
                    "runs: the same settings written), read the whole CAN bus listen-only (nothing is sent, no "
                    "OBD-II polling), and write every byte and frame with its receive time to an MCAP drive log "
                    "with the configuration: chunked (a crash loses at most `recording.chunk_interval_s`), "
                    "compressed, rotated by `recording.max_file_mb` / `max_file_s`. Nothing is published over "
                    "Zenoh: to record what the daemon decides, use `atlascar2 run --record DIR`. Ends on "
                    "Ctrl-C, SIGTERM or --duration (exit 0), or when writing fails, e.g. a full disk (exit 1).")
    parser.add_argument("-o", "--output", required=True, metavar="FILE", help="the drive log (.mcap) to write")
    parser.add_argument("--config", required=True, metavar="FILE", help="configuration file (YAML)")
    parser.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    parser.add_argument("--quiet", action="store_true", help="no progress line every second")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import asyncio
    import signal
    from pathlib import Path

    from daemon.commands.common import load_config_or_report
    from daemon.recording.errors import RecordingError
    from daemon.recording.recorder import RecorderState

    if args.duration is not None and args.duration <= 0:
        print("atlascar2 record: --duration must be positive", file=sys.stderr)
        return 2
    config = load_config_or_report(args.config, "atlascar2 record")
    if config is None:
        return 2
    output = Path(args.output)
    if output.exists() and output.is_dir():
        print(f"atlascar2 record: {output} is a directory: name the .mcap file to write", file=sys.stderr)
        return 2
    if config.enabled_sensors:
        from daemon.core import jit

        jit.configure_cache_dir(config.planner.jit_cache_dir)  # the clients' decoders have numba kernels
    from daemon.service.record import RecordSession

    session = RecordSession(config, output, config_source=str(args.config))

    def report(line: str) -> None:
        if not args.quiet:
            print(line, file=sys.stderr, flush=True)

    async def main() -> int:
        loop = asyncio.get_running_loop()
        for signum in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(signum, session.request_stop)
        status = await session.run(args.duration, report)
        print(f"atlascar2 record: {status.describe()}; files: {', '.join(str(f) for f in status.files)}",
              file=sys.stderr)
        return 1 if status.state is RecorderState.FAILED else 0

    try:
        return asyncio.run(main())
    except RecordingError as exc:
        print(f"atlascar2 record: {exc}", file=sys.stderr)
        return 2
