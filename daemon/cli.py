"""The `atlascar2` console script: one subcommand per module listed in `COMMANDS`.

A command module defines `register(subparsers)`, which adds its parser and sets `func=run`; `run(args)`
returns the exit code. Command modules import their heavy dependencies (numba, zenoh, python-can) inside
`run`, so that `atlascar2 --help` and `--version` stay instant.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from daemon import __version__

COMMANDS: tuple[str, ...] = (
    "daemon.commands.check_config",
    "daemon.commands.plan",
    "daemon.commands.can_dump",
    "daemon.commands.decode",
    "daemon.commands.import_log",
    "daemon.commands.log_info",
    "daemon.commands.record",
    "daemon.commands.replay",
    "daemon.commands.emulate",
    "daemon.commands.sensors",
    "daemon.commands.demo",
    "daemon.commands.warm_up",
    "daemon.commands.run",
    "daemon.commands.listen",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="atlascar2", description="ATLASCAR2 local navigation and driver-assist daemon.",
        allow_abbrev=False)  # else a subcommand's --log clashes with --log-level
    parser.add_argument("--version", action="version", version=f"atlascar2-nav {__version__}")
    parser.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"],
                        help="diagnostics on stderr (default INFO)")
    parser.add_argument("--log-format", default="text", choices=["text", "json"],
                        help="plain text lines or JSON lines (default text)")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module_name in COMMANDS:
        importlib.import_module(module_name).register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from daemon.core.logsetup import configure_logging

    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return 2
    configure_logging(args.log_level, args.log_format)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `atlascar2 decode ... | head`
        return 0


if __name__ == "__main__":
    sys.exit(main())
