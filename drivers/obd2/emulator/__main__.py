"""`python -m drivers.obd2.emulator`: an emulated i-MiEV on a python-can bus, in its own process."""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

from daemon.core.limits import number_arg
from drivers.obd2.state import Gear

if TYPE_CHECKING:
    from can.typechecking import CanFilter

    from drivers.obd2.emulator import EcuConfig
    from drivers.obd2.motion import MotionSource
    from drivers.obd2.socketcand.thread import ServerThread


def _int(text: str) -> int:
    return int(text, 0)


def _negative(text: str) -> tuple[int, int]:
    pid, _, code = text.partition("=")
    return int(pid, 0), int(code or "0x31", 0)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m drivers.obd2.emulator",
                                description="Emulated i-MiEV: broadcast frames and OBD-II answers. "
                                            "Never connect it to a real car's bus.")
    p.add_argument("--interface", default="virtual", help="python-can interface (default virtual)")
    p.add_argument("--channel", default="atlascar2", help="python-can channel (vcan0, ...)")
    p.add_argument("--bitrate", type=number_arg(10_000, 1_000_000, integer=True), default=None,
                   help="for adapters that set it; not for socketcan")
    p.add_argument("--dbc", default=None, help="DBC file (default: config/imiev.dbc)")
    motion = p.add_mutually_exclusive_group()
    motion.add_argument("--script", help="motion script: JSON/YAML list of {t_s, speed_mps, steering_wheel_deg, gear}")
    motion.add_argument("--simulate", action="store_true", help="drive a built-in accelerate-slalom-brake loop")
    p.add_argument("--speed-kmh", type=number_arg(-300.0, 300.0), default=0.0,
                   help="constant speed (without --script/--simulate)")
    p.add_argument("--steering-deg", type=number_arg(-900.0, 900.0), default=8.5,
                   help="constant steering-wheel angle, positive left")
    p.add_argument("--gear", default="P", choices=[g.value for g in Gear])
    p.add_argument("--no-broadcast", action="store_true", help="send no broadcast frames")
    p.add_argument("--period-scale", type=number_arg(1.0, 1000.0), default=1.0, metavar="K",
                   help="multiply every broadcast cycle time by K >= 1 (a test machine too slow for the real load)")
    p.add_argument("--ecus", type=_int, nargs="*", default=[0x7E8],
                   help="response ids of the answering ECUs (default 0x7E8; none = no OBD-II at all)")
    p.add_argument("--pids", type=_int, nargs="*", default=[0x0D],
                   help="supported PIDs besides the bitmaps (default 0x0D); 0x0D answers the motion's speed")
    p.add_argument("--delay", type=number_arg(0.0, 10.0), default=0.005, help="answer delay, s")
    p.add_argument("--silent", action="store_true", help="ECUs never answer")
    p.add_argument("--negative", type=_negative, action="append", default=[], metavar="PID=NRC",
                   help="answer PID with this negative response code (repeatable)")
    p.add_argument("--pending", type=number_arg(0, 100, integer=True), default=0,
                   help="0x78 'response pending' messages before each answer")
    p.add_argument("--flow-control-timeout", type=number_arg(0.0, 60.0), default=1.0, metavar="S",
                   help="abandon a multi-frame answer when no flow control comes within this (N_Bs), s")
    p.add_argument("--duration", type=number_arg(-1.0, 1e6), default=-1.0,
                   help="stop after this many seconds (default: run)")
    p.add_argument("--serve-socketcand", type=_endpoint, metavar="HOST:PORT", default=None,
                   help="also serve the bus over socketcand for other processes (python-can interface "
                        "'socketcand', channel = --channel); loopback only, port 0 = any free port")
    return p


def _endpoint(text: str) -> tuple[str, int]:
    from drivers.obd2.socketcand.server import is_loopback_address, parse_endpoint
    try:
        host, port = parse_endpoint(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    if not is_loopback_address(host):
        raise argparse.ArgumentTypeError(f"{host}: the emulator serves loopback addresses only (127.0.0.1)")
    return host, port


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    import logging
    import signal

    logging.basicConfig(level=logging.WARNING, format="emulator: %(levelname)s %(message)s")
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))

    from drivers.obd2.emulator import EcuConfig, speed_answer
    from drivers.obd2.errors import SocketcandError
    from drivers.obd2.guard import FUNCTIONAL_REQUEST_ID
    from drivers.obd2.motion import ConstantMotion, MotionSample, ScriptedMotion, SimulatedMotion

    if "multicast" in args.interface.lower():
        print("multicast CAN interfaces are not allowed", file=sys.stderr)
        return 2
    motion: MotionSource
    if args.script:
        motion = ScriptedMotion.from_file(args.script)
    elif args.simulate:
        motion = SimulatedMotion()
    else:
        motion = ConstantMotion(MotionSample(args.speed_kmh / 3.6, math.radians(args.steering_deg), Gear(args.gear)))
    pids = {pid: (speed_answer if pid == 0x0D else bytes(_pid_length(pid))) for pid in args.pids}
    ecus = [EcuConfig(response_id=rid, pids=dict(pids), delay_s=args.delay, silent=args.silent,
                      negative=dict(args.negative), pending=args.pending,
                      flow_control_timeout_s=args.flow_control_timeout) for rid in args.ecus]
    kwargs: dict[str, Any] = {"bitrate": args.bitrate} if args.bitrate and args.interface != "socketcan" else {}
    # The ECUs hear only what is addressed to them: the functional and physical request ids.
    requests_only: list[CanFilter] = [{"can_id": FUNCTIONAL_REQUEST_ID, "can_mask": 0x7FF, "extended": False},
                     {"can_id": 0x7E0, "can_mask": 0x7F8, "extended": False}]
    try:
        return _serve(args, motion, ecus, kwargs, requests_only)
    except SocketcandError as exc:  # the port is taken, say
        print(f"emulator: {exc}", file=sys.stderr)
        return 2


def _serve(args: argparse.Namespace, motion: MotionSource, ecus: list[EcuConfig], kwargs: dict[str, Any],
           requests_only: list[CanFilter]) -> int:
    import can

    from drivers.obd2.dbc import load_dbc
    from drivers.obd2.emulator import EcuEmulator

    with contextlib.ExitStack() as stack:
        bus = stack.enter_context(can.Bus(interface=args.interface, channel=args.channel, can_filters=requests_only,
                                          **kwargs))
        emulator = EcuEmulator(bus, load_dbc(args.dbc), motion=motion, ecus=ecus, broadcast=not args.no_broadcast,
                               period_scale=args.period_scale)
        ready = f"emulator ready on {args.interface}:{args.channel}"
        server = None
        if args.serve_socketcand is not None:
            server = stack.enter_context(_socketcand(args, kwargs))
            ready += f"; socketcand on {server.server.host}:{server.port} bus {args.channel}"
        elif args.interface == "virtual":
            print("emulator: a virtual bus exists only inside this process; add --serve-socketcand 127.0.0.1:29536 "
                  "to reach it from another one", file=sys.stderr)
        print(ready, flush=True)
        with contextlib.suppress(KeyboardInterrupt):
            emulator.run_for(args.duration)
        print(f"emulator: {emulator.summary()}", file=sys.stderr, flush=True)
        if server is not None:
            print(f"emulator: {server.status().summary()}", file=sys.stderr, flush=True)
    return 0


@contextlib.contextmanager
def _socketcand(args: argparse.Namespace, kwargs: dict[str, Any]) -> Iterator[ServerThread]:
    """The socketcand server on a bus handle of its own (a second virtual bus, a second socket on vcan0)."""
    import can

    from drivers.obd2.socketcand.thread import ServerThread

    host, port = args.serve_socketcand
    with (can.Bus(interface=args.interface, channel=args.channel, **kwargs) as served,
          ServerThread(served, args.channel, host, port) as server):
        yield server


def _pid_length(pid: int) -> int:
    from drivers.obd2.pids import BY_NUMBER
    return BY_NUMBER[pid].length if pid in BY_NUMBER else 1


if __name__ == "__main__":
    sys.exit(main())
