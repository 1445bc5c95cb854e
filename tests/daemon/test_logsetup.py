"""Logging: plain text by default, JSON lines on request, extra fields kept."""

from __future__ import annotations

import io
import json
import logging

import pytest

from daemon.core.logsetup import configure_logging


@pytest.fixture(autouse=True)
def _restore_root_logger():  # type: ignore[no-untyped-def]
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    yield
    root.handlers[:] = handlers
    root.setLevel(level)


def test_text_format_has_level_logger_and_message() -> None:
    stream = io.StringIO()
    configure_logging("INFO", "text", stream=stream)
    logging.getLogger("drivers.sick.link").info("connected to %s", "lms_left")
    logging.getLogger("x").debug("hidden")
    assert stream.getvalue() == "INFO drivers.sick.link: connected to lms_left\n"


def test_json_lines_carry_extra_fields() -> None:
    stream = io.StringIO()
    configure_logging("DEBUG", "json", stream=stream)
    logging.getLogger("planner").warning("stale scan", extra={"sensor": "ldmrs", "age_s": 0.31})
    entry = json.loads(stream.getvalue())
    assert entry["level"] == "WARNING" and entry["logger"] == "planner" and entry["msg"] == "stale scan"
    assert entry["sensor"] == "ldmrs" and entry["age_s"] == 0.31


def test_unknown_format_is_refused() -> None:
    with pytest.raises(ValueError, match="expected 'text' or 'json'"):
        configure_logging("INFO", "xml")


def test_the_default_handler_follows_stderr_when_it_is_replaced(monkeypatch: pytest.MonkeyPatch) -> None:
    first, second = io.StringIO(), io.StringIO()
    monkeypatch.setattr("sys.stderr", first)
    configure_logging("INFO", "text")
    logging.getLogger("a").info("one")
    first.close()  # e.g. the capture of the test that set logging up has ended
    monkeypatch.setattr("sys.stderr", second)
    logging.getLogger("a").info("two")
    assert second.getvalue() == "INFO a: two\n"
