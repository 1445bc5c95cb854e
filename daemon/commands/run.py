"""`atlascar2 run --config FILE [--record DIR]`: the daemon (docs/daemon.md), as systemd runs it on the car;
with `--record`, also a drive log of everything it receives and publishes (docs/recording.md)."""

from __future__ import annotations

import argparse
import sys


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "run", help="run the navigation and driver-assist daemon",
        description="Read the lidars and the CAN bus of the configuration, plan on every scan of the trigger "
                    "sensor, and publish decisions, warnings, health and the dashboard's view over Zenoh "
                    "(docs/zenoh-api.md). Under systemd (Type=notify) it reports READY, STATUS and the "
                    "watchdog. SIGTERM or SIGINT stops it cleanly (exit 0).")
    parser.add_argument("--config", required=True, metavar="FILE", help="configuration file (YAML)")
    parser.add_argument("--record", metavar="DIR", default=None,
                        help="also record a drive log into DIR (created if missing): every lidar byte and CAN "
                             "frame it receives and the keys of `recording.outputs` it publishes, in "
                             "DIR/atlascar2_<UTC>.mcap, rotated by `recording.max_file_mb` / `max_file_s`. A full "
                             "disk stops the recording (health: recorder failed), never the daemon")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import asyncio
    import logging
    import signal

    from daemon.commands.common import load_config_or_report
    from daemon.core.errors import Atlascar2Error

    config = load_config_or_report(args.config, "atlascar2 run")
    if config is None:
        return 2
    from daemon.core.logsetup import configure_logging

    if args.log_level == "INFO":  # the configuration's level unless the command line set one
        configure_logging(config.logging.level, config.logging.format if args.log_format == "text"
                          else args.log_format)
    if config.enabled_sensors:  # without a lidar nothing is planned, and numba is never loaded
        from daemon.core import jit

        jit.configure_cache_dir(config.planner.jit_cache_dir)
    # Only now the modules that import numba kernels: the cache directory is fixed when they are imported.
    from daemon.service.daemon import NavDaemon

    log = logging.getLogger("atlascar2.run")
    recording = None
    if args.record is not None:
        from pathlib import Path

        from daemon.core.clock import SystemClock
        from daemon.service.recording import RecordingTap, record_path

        directory = Path(args.record)
        try:
            directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            print(f"atlascar2 run: --record {directory}: {exc.strerror or exc}", file=sys.stderr)
            return 2
        clock = SystemClock()
        recording = RecordingTap(config, record_path(directory, clock.wall_ns()), clock=clock,
                                 config_source=str(args.config))

    async def main() -> None:
        daemon = NavDaemon(config, recording=recording)
        loop = asyncio.get_running_loop()
        for signum in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(signum, daemon.request_stop)
        log.info("starting: %d sensor(s), CAN %s:%s, Zenoh %s on %s", len(config.enabled_sensors),
                 config.can.interface, config.can.channel, config.zenoh.mode,
                 ", ".join(config.zenoh.listen or config.zenoh.connect))
        await daemon.run()
        log.info("stopped")

    try:
        asyncio.run(main())
    except Atlascar2Error as exc:
        print(f"atlascar2 run: {exc}", file=sys.stderr)
        return 1
    return 0
