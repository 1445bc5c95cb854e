"""`atlascar2 emulate`: run SICK device emulators on loopback, with faults typed on stdin.

    atlascar2 emulate --config config/loopback.yaml          # one emulator per sensor of the file
    atlascar2 emulate lms --port 22112 --protocol cola-b --source ../shared/data/sick/lms111_colab_20210302.json
    atlascar2 emulate ldmrs --port 22002

Only loopback addresses are served: a sensor whose `host` is not 127.0.0.0/8 or ::1 is refused. While
running, one command per line on stdin applies a fault to every emulator: `drop`, `refuse S`, `stall S`,
`garbage N`, `truncate [N]`, `delay S`, `status`, `quit`. `--duration S` stops after S seconds.
"""

from __future__ import annotations

import argparse
import asyncio
import ipaddress
import sys
from typing import Any

from daemon.core.limits import number_arg


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "emulate", help="run SICK LMS1xx / LD-MRS emulators on loopback (fault injection on stdin)",
        description="Serve emulated SICK sensors on 127.0.0.1 for the daemon, demos and robustness tests. "
                    "See docs/sick.md.")
    parser.add_argument("device", nargs="?", choices=("lms", "ldmrs"), help="one device (or use --config)")
    parser.add_argument("--config", help="start one emulator per sensor of this configuration file")
    parser.add_argument("--host", default="127.0.0.1", help="loopback address to bind (default 127.0.0.1)")
    parser.add_argument("--port", type=number_arg(0, 65535, integer=True), default=None,
                        help="TCP port (default: the protocol's, 0 = any)")
    parser.add_argument("--protocol", choices=("cola-a", "cola-b"), default="cola-b", help="LMS1xx framing")
    parser.add_argument("--source", help="LMS1xx: a Wireshark JSON capture whose scans are replayed in a loop")
    parser.add_argument("--duration", type=number_arg(0.0, 1e6), default=None, help="stop after this many seconds")
    parser.set_defaults(func=run)


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _lms(host: str, port: int, protocol: str, source: str | None) -> Any:
    from drivers.sick.lms.emulator import LmsEmulator
    from drivers.sick.lms.framing import Framing
    from drivers.sick.sources import emulator_scans

    framing: Framing = protocol  # type: ignore[assignment]  # argparse's choices: a CoLa framing
    return LmsEmulator(emulator_scans("lms", source), framing=framing, host=host, port=port)


def _ldmrs(host: str, port: int) -> Any:
    from drivers.sick.ldmrs.emulator import LdmrsEmulator
    from drivers.sick.sources import emulator_scans

    return LdmrsEmulator(emulator_scans("ldmrs"), host=host, port=port)


def build_emulators(args: argparse.Namespace) -> list[tuple[str, Any]]:
    """(label, emulator) for the command line; ValueError with a message for anything not allowed."""
    if args.config:
        from daemon.core.config import load_config

        config = load_config(args.config)
        out = []
        for name, sensor in config.sensors.items():
            if not sensor.enabled:
                continue
            if not _is_loopback(sensor.host):
                raise ValueError(f"sensor {name!r} has host {sensor.host}: only loopback sensors are emulated "
                                 "(use config/loopback.yaml)")
            if sensor.kind == "lms1xx":
                out.append((name, _lms(sensor.host, sensor.effective_port, sensor.effective_protocol, args.source)))
            else:
                out.append((name, _ldmrs(sensor.host, sensor.effective_port)))
        return out
    if args.device is None:
        raise ValueError("name a device (lms or ldmrs) or give --config")
    if not _is_loopback(args.host):
        raise ValueError(f"--host {args.host}: the emulators bind loopback addresses only")
    if args.device == "lms":
        port = args.port if args.port is not None else (2111 if args.protocol == "cola-a" else 2112)
        return [("lms", _lms(args.host, port, args.protocol, args.source))]
    return [("ldmrs", _ldmrs(args.host, args.port if args.port is not None else 12002))]


def apply_command(line: str, emulators: list[tuple[str, Any]]) -> str:
    """Apply one stdin command to every emulator; returns what to print."""
    words = line.split()
    if not words:
        return ""
    verb, rest = words[0].lower(), words[1:]
    try:
        value = float(rest[0]) if rest else None
    except ValueError:
        return f"not a number: {rest[0]!r}"
    for _, emu in emulators:
        if verb == "drop":
            emu.drop_connections()
        elif verb == "refuse":
            emu.refuse_for(value or 1.0)
        elif verb == "stall":
            emu.stall(value or 1.0)
        elif verb == "garbage":
            emu.send_garbage(size=int(value or 64))
        elif verb == "truncate":
            emu.truncate_next(int(value or 1))
        elif verb == "delay":
            emu.set_delay(value or 0.0)
        elif verb == "status":
            pass
        else:
            return f"unknown command {verb!r}: drop, refuse S, stall S, garbage N, truncate [N], delay S, status, quit"
    return "; ".join(f"{label}: port {emu.port}, {emu.client_count} client(s), {emu.telegrams_sent} telegrams sent"
                     for label, emu in emulators)


async def _serve(emulators: list[tuple[str, Any]], duration: float | None) -> None:
    for label, emu in emulators:
        port = await emu.start()
        print(f"{label}: {type(emu).__name__} on {emu.host}:{port}", flush=True)
    loop = asyncio.get_running_loop()
    end = loop.time() + duration if duration is not None else None
    lines: asyncio.Queue[str | None] = asyncio.Queue()
    fd = _watch_stdin(loop, lines)
    try:
        while True:
            timeout = None if end is None else max(0.0, end - loop.time())
            try:
                line = await asyncio.wait_for(lines.get(), timeout)
            except TimeoutError:
                return
            if line is None:  # stdin closed: serve until the duration ends (or forever)
                await asyncio.sleep(timeout if timeout is not None else float("inf"))
                return
            if line.strip().lower() in ("quit", "exit"):
                return
            message = apply_command(line, emulators)
            if message:
                print(message, flush=True)
    finally:
        if fd is not None:
            loop.remove_reader(fd)
        for _, emu in emulators:
            await emu.stop()


def _watch_stdin(loop: asyncio.AbstractEventLoop, lines: asyncio.Queue[str | None]) -> int | None:
    """Feed stdin lines to `lines` from the event loop (no thread that could block the exit)."""
    try:
        fd = sys.stdin.fileno()

        def readable() -> None:
            line = sys.stdin.readline()
            if not line:
                loop.remove_reader(fd)
            lines.put_nowait(line or None)

        loop.add_reader(fd, readable)
        return fd
    except (AttributeError, OSError, ValueError):  # no stdin, or a regular file / /dev/null (not pollable)
        lines.put_nowait(None)
        return None


def run(args: argparse.Namespace) -> int:
    from daemon.core.errors import ConfigError

    try:
        emulators = build_emulators(args)
    except (ValueError, ConfigError) as exc:
        print(f"atlascar2 emulate: {exc}", file=sys.stderr)
        return 2
    if not emulators:
        print("atlascar2 emulate: no enabled sensor to emulate", file=sys.stderr)
        return 2
    try:
        asyncio.run(_serve(emulators, args.duration))
    except OSError as exc:
        print(f"atlascar2 emulate: {exc}", file=sys.stderr)
        return 1
    return 0
