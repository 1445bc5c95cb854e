"""Logging set-up: the standard logging module, plain text to stderr, or JSON lines.

Under systemd, journald adds its own timestamps, so the text format leaves them out unless asked.
Modules log through `logging.getLogger(__name__)`; this module only configures the root handler.
"""

from __future__ import annotations

import json
import logging
import sys
from typing import TextIO

_RESERVED = set(vars(logging.makeLogRecord({})).keys()) | {"message", "asctime"}


class JsonLinesFormatter(logging.Formatter):
    """One JSON object per record: time, level, logger, message, and any `extra=` fields."""

    def format(self, record: logging.LogRecord) -> str:
        entry: dict[str, object] = {
            "t": round(record.created, 6),
            "level": record.levelname,
            "logger": record.name,
            "msg": record.getMessage(),
        }
        for key, value in vars(record).items():
            if key not in _RESERVED and not key.startswith("_"):
                entry[key] = value
        if record.exc_info:
            entry["exc"] = self.formatException(record.exc_info)
        return json.dumps(entry, default=str)


class _CurrentStderrHandler(logging.StreamHandler):
    """Writes to `sys.stderr` as it is when each record is emitted, not as it was when logging was set up: a
    stderr replaced later (a test's capture, a redirection) is followed, and a closed one is never written."""

    @property
    def stream(self) -> TextIO:
        return sys.stderr

    @stream.setter
    def stream(self, _value: object) -> None:
        pass


def configure_logging(level: str = "INFO", fmt: str = "text", *, timestamps: bool = False,
                      stream: TextIO | None = None) -> None:
    """Replace the root logger's handlers with one handler in the chosen format, on `stream` or stderr."""
    handler = logging.StreamHandler(stream) if stream is not None else _CurrentStderrHandler()
    if fmt == "json":
        handler.setFormatter(JsonLinesFormatter())
    elif fmt == "text":
        prefix = "%(asctime)s " if timestamps else ""
        handler.setFormatter(logging.Formatter(prefix + "%(levelname)s %(name)s: %(message)s"))
    else:
        raise ValueError(f"unknown log format {fmt!r}: expected 'text' or 'json'")
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level.upper())
