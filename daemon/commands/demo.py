"""`atlascar2 demo`: the whole chain on loopback, printing one line per planning cycle (docs/demo.md)."""

from __future__ import annotations

import argparse
import sys


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "demo", help="run emulated sensors and car on loopback through the real drivers, fusion and planner",
        description="Start two LMS151 emulators, an LD-MRS emulator and an i-MiEV ECU emulator (python-can "
                    "virtual bus) on 127.0.0.1, all seeing one synthetic road, connect the real drivers to "
                    "them, and fuse and plan every 80 ms, printing one line per cycle: the advised road-wheel "
                    "steering and speed, the vehicle speed from CAN, the distance to obstacles, the sensors "
                    "used and warnings. At t = 8 s the LD-MRS emulator stalls for 1 s to show the freshness "
                    "handling: no decision is published from stale inputs. Ctrl-C ends it with a summary.")
    parser.add_argument("--config", default="config/loopback.yaml", metavar="FILE",
                        help="configuration (default config/loopback.yaml; sensors must be on loopback and the "
                             "CAN interface 'virtual')")
    parser.add_argument("--seconds", type=float, default=None, metavar="N",
                        help="stop after N seconds of cycles (default: run until Ctrl-C)")
    parser.add_argument("--json", action="store_true", help="JSON lines instead of text")
    parser.add_argument("--stall-at", type=float, default=8.0, metavar="S",
                        help="when the LD-MRS emulator stalls, seconds after the first cycle (default 8; "
                             "negative: no fault)")
    parser.add_argument("--stall-for", type=float, default=1.0, metavar="S",
                        help="how long it stalls (default 1 s)")
    parser.add_argument("--verbose", action="store_true",
                        help="also show the drivers' and emulators' own log lines (default: errors only; every "
                             "state change is a demo line anyway)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import asyncio
    import signal

    from daemon.config import load_config
    from daemon.demo.pipeline import DemoPipeline
    from daemon.demo.rig import Fault, Scenario
    from daemon.demo.render import HEADER, json_line, summary_text, text_line
    from daemon.errors import Atlascar2Error

    import logging

    if not args.verbose:
        logging.getLogger().setLevel(logging.ERROR)
    if args.seconds is not None and args.seconds <= 0:
        print("atlascar2 demo: --seconds must be positive", file=sys.stderr)
        return 2
    try:
        config = load_config(args.config)
    except Atlascar2Error as exc:
        print(f"atlascar2 demo: {exc}", file=sys.stderr)
        return 2
    if config.planner.jit_cache_dir is not None:
        from planner import jit

        jit.configure_cache_dir(config.planner.jit_cache_dir)
    faults = (Fault("ldmrs", args.stall_at, args.stall_for),) if args.stall_at >= 0 and "ldmrs" in config.sensors \
        else ()

    header = [not args.json]  # printed with the first line, so that a refused start prints only the error

    def emit(item: object) -> None:
        line = json_line(item) if args.json else text_line(item)  # type: ignore[arg-type]
        if header[0]:
            line, header[0] = HEADER + "\n" + line, False
        sys.stdout.write(line + "\n")
        sys.stdout.flush()

    async def main() -> int:
        pipeline = DemoPipeline(config, Scenario(faults=faults), on_event=emit)
        loop = asyncio.get_running_loop()
        for signum in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(signum, pipeline.request_stop)
        summary = await pipeline.run(args.seconds)
        sys.stdout.write((json_line(summary) if args.json else summary_text(summary)) + "\n")
        return 0

    try:
        return asyncio.run(main())
    except Atlascar2Error as exc:
        print(f"atlascar2 demo: {exc}", file=sys.stderr)
        return 2
