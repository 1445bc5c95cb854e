"""`atlascar2 replay LOG`: a drive log served to an unchanged daemon (hardware in the loop), or, with `--fast`,
through the daemon's runtime on recorded time (docs/replay.md).

    atlascar2 replay drive.mcap --config car.yaml                     # HIL: emulators + CAN bus, original timing
    atlascar2 replay drive.mcap --fast -o out.mcap                    # the decisions, as fast as the CPU allows
    atlascar2 replay drive.mcap --fast --compare ref.mcap             # exit 1 on any difference
    atlascar2 replay drive.mcap --fast --set planner.hypotheses.steering_step_deg=1.5 -o what_if.mcap

Exit status: 0; 1 when `--compare` found differences (or HIL replay failed on the way); 2 for a usage, log or
configuration error (nothing replayed).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from daemon.core.limits import number_arg

PROG = "atlascar2 replay"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "replay", help="replay a drive log: to an unchanged daemon (HIL), or --fast through the runtime",
        description="Without --fast: serve the log's lidar streams from the emulators on loopback and play its "
                    "CAN frames onto a python-can interface at the recorded timing, for an unchanged "
                    "`atlascar2 run`. With --fast: feed the log's inputs through the daemon's own runtime on "
                    "recorded time, as fast as the CPU allows; two runs give byte-identical outputs. "
                    "See docs/replay.md.")
    parser.add_argument("log", help="drive log: an .mcap file, a rotated set's directory")
    parser.add_argument("--config", "-c", metavar="FILE",
                        help="configuration (default with --fast: the one recorded in the log)")
    parser.add_argument("--fast", action="store_true", help="fast deterministic replay (no sockets, no waiting)")
    parser.add_argument("-o", "--output", metavar="FILE", help="--fast: write the outputs to this drive log")
    parser.add_argument("--compare", metavar="REF", help="--fast: compare decisions and warnings with REF (a "
                        "drive log: a recording or an earlier replay's output); exit 1 on any difference")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE",
                        help="change a setting for this replay, e.g. planner.hypotheses.steering_step_deg=1.5 "
                             "(repeatable; YAML values)")
    parser.add_argument("--tolerance", action="append", default=[], metavar="FIELD=ABS",
                        help="--compare: absolute tolerance of one float field (a decision field or a warning "
                             "figure), e.g. min_dist_to_obstacles_m=0.005 (repeatable)")
    parser.add_argument("--float-tolerance", type=number_arg(0.0, 1e9), default=1e-9, metavar="ABS",
                        help="--compare: absolute tolerance of every other float (default 1e-9)")
    parser.add_argument("--time-tolerance", type=number_arg(0.0, 10.0), default=0.0, metavar="S",
                        help="--compare: how far apart timer decisions and warning changes may be to pair, and "
                             "ages may differ, s (default 0: replay against replay is exact)")
    parser.add_argument("--show", type=number_arg(0, 1_000_000, integer=True), default=50, metavar="N",
                        help="--compare: print at most N differences (default 50; all are counted)")
    parser.add_argument("--verbose", action="store_true", help="--fast: also the links' log lines (INFO)")
    parser.add_argument("--start", type=number_arg(0.0, 1e9), default=None, metavar="S",
                        help="begin S seconds after the log's start")
    parser.add_argument("--end", type=number_arg(0.0, 1e9), default=None, metavar="S",
                        help="end S seconds after the log's start")
    parser.add_argument("--dashboard", action="store_true",
                        help="--fast: also build the dashboard's hypotheses, obstacles and free space (slow)")
    parser.add_argument("--speed", type=number_arg(0.0, 1000.0, above=True), default=1.0, metavar="X",
                        help="HIL: play at X times the recorded speed (default 1)")
    parser.add_argument("--loop", action="store_true", help="HIL: start again at the end, until Ctrl-C")
    parser.add_argument("--no-wait", action="store_true",
                        help="HIL: start playing at once, not when the daemon streams from every emulator")
    parser.add_argument("--interface", help="HIL: python-can interface for the CAN frames (socketcan: vcan* only; "
                        "default: the configuration's)")
    parser.add_argument("--channel", help="HIL: CAN channel (default: the configuration's)")
    parser.add_argument("--bus", help="HIL: the log's CAN bus to play (default: the configuration's channel, or "
                                      "the log's only bus)")
    parser.add_argument("--socketcand", metavar="HOST:PORT",
                        help="HIL: also serve the replayed bus over socketcand on this loopback endpoint, for a "
                             "daemon in another process")
    parser.add_argument("--daemon-config", metavar="FILE",
                        help="HIL: write the configuration the daemon should run with here (where it finds the "
                             "emulators and the bus)")
    parser.add_argument("--no-progress", action="store_true", help="no progress line")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if not args.fast:
        fast_only = [flag for flag, given in (("-o", args.output), ("--compare", args.compare),
                                              ("--dashboard", args.dashboard)) if given]
        if fast_only:
            print(f"{PROG}: {', '.join(fast_only)}: need --fast (HIL replay serves a daemon of its own)",
                  file=sys.stderr)
            return 2
        return _hil(args)
    hil_only = [flag for flag, given in (("--speed", args.speed != 1.0), ("--loop", args.loop),
                                         ("--no-wait", args.no_wait), ("--interface", args.interface),
                                         ("--channel", args.channel), ("--bus", args.bus),
                                         ("--socketcand", args.socketcand),
                                         ("--daemon-config", args.daemon_config)) if given]
    if hil_only:
        print(f"{PROG}: {', '.join(hil_only)}: for HIL replay only, not with --fast", file=sys.stderr)
        return 2
    return _fast(args)


def _hil(args: argparse.Namespace) -> int:
    import asyncio
    import importlib
    from pathlib import Path

    socketcand = None
    if args.socketcand is not None:
        host, _, port = args.socketcand.rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            print(f"{PROG}: --socketcand {args.socketcand!r}: expected HOST:PORT on loopback", file=sys.stderr)
            return 2
        socketcand = (host, int(port))
    # daemon.replay.hil's entry point (its options and run_hil_command) is the HIL replay's; typed there
    hil: Any = importlib.import_module("daemon.replay.hil")
    if not hasattr(hil, "run_hil_command"):  # a build without the HIL entry point: say so, never a traceback
        print(f"{PROG}: hardware-in-the-loop replay is not in this build; use --fast", file=sys.stderr)
        return 2
    options = hil.HilOptions(speed=args.speed, start_s=args.start, end_s=args.end, loop=args.loop,
                             wait=not args.no_wait, can_bus=args.bus, serve_socketcand=socketcand,
                             overrides=tuple(args.overrides),
                             daemon_config_out=None if args.daemon_config is None else Path(args.daemon_config))
    try:
        code: int = asyncio.run(hil.run_hil_command(args.log, args.config, options, interface=args.interface,
                                                    channel=args.channel, progress=not args.no_progress))
    except KeyboardInterrupt:
        return 0
    return code


def _tolerances(args: argparse.Namespace) -> Any:
    import math

    from daemon.replay.compare import Tolerances

    floats: dict[str, float] = {}
    for item in args.tolerance:
        name, sep, text = item.partition("=")
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not sep or not name or not math.isfinite(value) or value < 0:
            raise ValueError(f"--tolerance {item!r}: expected FIELD=ABS with ABS a number >= 0")
        floats[name.strip()] = value
    return Tolerances(floats=floats, default_float=args.float_tolerance, time_s=args.time_tolerance)


def _fast(args: argparse.Namespace) -> int:
    from pathlib import Path

    from daemon.core.errors import ConfigError
    from daemon.recording.errors import RecordingError
    from daemon.replay.errors import ReplayError

    try:
        tolerances = _tolerances(args)
    except ValueError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2
    if args.output is not None and Path(args.output).resolve() == Path(args.log).resolve():
        print(f"{PROG}: -o {args.output} is the log being replayed", file=sys.stderr)
        return 2
    try:
        return _fast_run(args, tolerances)
    except (ConfigError, RecordingError, ReplayError) as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:  # an empty window, an empty log
        print(f"{PROG}: {args.log}: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a log, a reference or an output that cannot be opened
        print(f"{PROG}: {exc.filename or args.log}: {exc.strerror or exc}", file=sys.stderr)
        return 2


def _fast_run(args: argparse.Namespace, tolerances: Any) -> int:
    import logging

    drivers_log = logging.getLogger("drivers")
    level = drivers_log.level
    if not args.verbose:  # each recorded connect and start-up would be logged again: warnings only
        drivers_log.setLevel(logging.WARNING)
    try:
        return _fast_replay(args, tolerances)
    finally:  # the command may run inside a longer-lived process (tests, a notebook): leave logging as it was
        drivers_log.setLevel(level)


def _fast_replay(args: argparse.Namespace, tolerances: Any) -> int:
    import time

    from daemon.recording.reader import DriveLog
    from daemon.replay.config import replay_config
    from daemon.replay.fast import replay_to_file

    log = DriveLog.open(args.log)
    for damage in log.damage:
        print(f"{PROG}: {damage}; replaying what comes before it", file=sys.stderr)
    config, notes = replay_config(log, args.config, args.overrides)
    reference = None
    if args.compare is not None:
        from daemon.replay.compare import outputs_of

        ref_log = DriveLog.open(args.compare)
        prefix = config.zenoh.key_prefix
        reference = outputs_of(ref_log.messages(topics=[f"{prefix}/decision", f"{prefix}/warnings"]))
        if not reference:
            print(f"{PROG}: --compare {args.compare}: it holds no decisions or warnings under {prefix}/ to compare "
                  "with (a log from `atlascar2 record` has none: record with `run --record`, or replay it with "
                  "-o first)", file=sys.stderr)
            return 2
    started = time.perf_counter()
    result = replay_to_file(log, config, args.output, start_s=args.start, end_s=args.end, dashboard=args.dashboard,
                            config_source=args.config, overrides=args.overrides)
    took = time.perf_counter() - started
    for note in notes + result.notes:
        print(f"{PROG}: note: {note}", file=sys.stderr)
    rate = f", {result.log_seconds / took:.0f} x real time" if took > 0 else ""
    print(f"{PROG}: {result.summary()}; {took:.2f} s{rate}" + (f"; written to {args.output}" if args.output else ""),
          file=sys.stderr)
    if reference is None:
        return 0
    from daemon.replay.compare import compare_runs

    comparison = compare_runs(reference, result.outputs, tolerances)
    differences = comparison.differences
    origin = log.start_ns or 0
    shown = int(args.show)
    for difference in differences[:shown]:
        print(difference.describe(origin))
    if len(differences) > shown:
        print(f"... and {len(differences) - shown} more")
    compared = comparison.reference_decisions
    if not differences:
        print(f"no differences: {compared} reference decisions and their warnings agree with the replay")
        return 0
    print(f"{len(differences)} differences against {args.compare}: of {compared} reference decisions "
          f"{len(comparison.pairs)} paired with the replay's {comparison.replayed_decisions}, "
          f"{comparison.agreeing} agreeing in every field")
    return 1
