"""`atlascar2 demo`: the emulated car on loopback, the daemon, and `atlascar2 listen`'s view of it (docs/demo.md).

Three parts in one process, as they would be three on the car: `sim.rig.EmulatedCar` (two LMS151 and an
LD-MRS emulator on 127.0.0.1 ray-casting one synthetic road, the ECU emulator on python-can's `virtual`
bus), `NavDaemon` exactly as `atlascar2 run` runs it (its Zenoh session listening on the configuration's
loopback endpoint), and a Zenoh client that reads the daemon's queryable and subscribes to its keys,
printing what `atlascar2 listen` prints. At `--stall-at` the LD-MRS emulator stalls: degraded decisions
from the two LMS151, a `sensor_degraded` warning, then recovery.
"""

from __future__ import annotations

import argparse
import sys

from daemon.core.limits import number_arg


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "demo", help="run the daemon against emulated sensors and car on loopback, with the listen view",
        description="Start two LMS151 emulators, an LD-MRS emulator and an i-MiEV ECU emulator on 127.0.0.1 "
                    "(python-can virtual bus), run the daemon against them, and print `atlascar2 listen`'s view "
                    "of it over Zenoh: decisions, warnings by level, health. At --stall-at the LD-MRS emulator "
                    "stalls: degraded decisions from the LMS151s, then recovery. Ctrl-C ends it with a summary.")
    parser.add_argument("--config", default=None, metavar="FILE",
                        help="configuration (default config/loopback.yaml, here or in the source tree; sensors "
                             "must be on loopback and the CAN interface 'virtual')")
    parser.add_argument("--seconds", type=number_arg(0.0, 1e6, above=True), default=None, metavar="N",
                        help="stop after N seconds (default: run until Ctrl-C)")
    parser.add_argument("--stall-at", type=number_arg(-1e6, 1e6), default=6.0, metavar="S",
                        help="when the LD-MRS emulator stalls, seconds after the daemon is ready (default 6; "
                             "negative: no fault)")
    parser.add_argument("--stall-for", type=number_arg(0.0, 3600.0), default=3.0, metavar="D",
                        help="how long (default 3 s)")
    parser.add_argument("--every", type=number_arg(0.0, 3600.0), default=0.5, metavar="S",
                        help="print a decision at most every S seconds (default 0.5)")
    parser.add_argument("--json", action="store_true", help="every message as a JSON line instead of the view")
    parser.add_argument("--verbose", action="store_true", help="also the daemon's and emulators' log lines")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import asyncio
    import logging

    from daemon.core.config import load_config
    from daemon.core.errors import Atlascar2Error

    if not args.verbose:
        logging.getLogger().setLevel(logging.ERROR)
    if (args.seconds is not None and args.seconds <= 0) or args.stall_for <= 0:
        print("atlascar2 demo: --seconds and --stall-for must be positive", file=sys.stderr)
        return 2
    try:
        config = load_config(args.config or _default_config())
    except Atlascar2Error as exc:
        print(f"atlascar2 demo: {exc}", file=sys.stderr)
        return 2
    from daemon.core import jit

    jit.configure_cache_dir(config.planner.jit_cache_dir)
    from daemon.commands.demo.show import run_demo

    print("atlascar2 demo: starting on 127.0.0.1 (the first run compiles the numba kernels, ~20 s; later runs "
          "load them from the cache)", file=sys.stderr, flush=True)
    try:
        return asyncio.run(run_demo(config, args))
    except Atlascar2Error as exc:
        print(f"atlascar2 demo: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0


def _default_config() -> str:
    """config/loopback.yaml of the current directory, else of the source tree this package runs from."""
    from pathlib import Path

    here = Path("config/loopback.yaml")
    tree = Path(__file__).resolve().parents[3] / "config" / "loopback.yaml"
    return str(here if here.exists() or not tree.exists() else tree)
