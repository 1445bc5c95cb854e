"""The latest-wins mailbox and the sd_notify client (against a fake NOTIFY_SOCKET)."""

from __future__ import annotations

import contextlib
import os
import socket
from pathlib import Path

from daemon.runtime.mailbox import Mailbox
from daemon.service.notify import Notifier


def test_a_mailbox_keeps_only_the_newest_and_counts_what_nobody_took() -> None:
    box: Mailbox[int] = Mailbox()
    assert box.take() is None and not box.fresh
    for value in range(1000):  # a flood: memory stays one value
        box.put(value)
    assert box.overwritten == 999 and box.puts == 1000 and box.fresh
    assert box.take() == 999 and not box.fresh
    assert box.peek() == 999  # reused by a later cycle until replaced; the freshness rule judges its age
    box.put(1000)
    assert box.overwritten == 999  # the previous value was taken: not a drop


def _receiver(tmp_path: Path) -> tuple[socket.socket, str]:
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(2.0)
    return sock, path


def test_notify_sends_key_value_lines_to_the_socket(tmp_path: Path) -> None:
    sock, path = _receiver(tmp_path)
    notifier = Notifier.from_environment({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000"})
    try:
        assert notifier.active and notifier.watchdog_interval_s == 1.0
        assert notifier.notify(READY=1, STATUS="ok: three\nlines")
        assert sock.recv(4096).decode() == "READY=1\nSTATUS=ok: three lines"
    finally:
        notifier.close()
        sock.close()


def test_abstract_socket_names_start_with_an_at_sign() -> None:
    name = f"atlascar2-test-{os.getpid()}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    sock.settimeout(2.0)
    notifier = Notifier(f"@{name}")
    try:
        assert notifier.notify(WATCHDOG=1)
        assert sock.recv(64) == b"WATCHDOG=1"
    finally:
        notifier.close()
        sock.close()


def test_a_supervisor_that_does_not_read_never_blocks_the_sender(tmp_path: Path) -> None:
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    notifier = Notifier(path)
    try:
        sent = [notifier.notify(WATCHDOG=1) for _ in range(200)]  # a blocking send would hang here at the queue's limit
        queued = sent.count(True)
        assert 0 < queued < 200 and notifier.dropped == 200 - queued and not any(sent[queued:])
        sock.setblocking(False)
        received = 0
        with contextlib.suppress(BlockingIOError):
            while sock.recv(64) == b"WATCHDOG=1":
                received += 1
        assert received == queued
        assert notifier.notify(STATUS="reading again")  # once the queue has room, sends go through
    finally:
        notifier.close()
        sock.close()


def test_outside_systemd_every_call_is_a_no_op_and_a_vanished_socket_is_not_fatal(tmp_path: Path) -> None:
    quiet = Notifier.from_environment({})
    assert not quiet.active and quiet.watchdog_interval_s is None and not quiet.notify(READY=1)
    gone = Notifier(str(tmp_path / "nobody-listens"))
    try:
        assert not gone.notify(READY=1)  # logged once, never raised
    finally:
        gone.close()


def test_the_watchdog_belongs_to_the_process_systemd_named() -> None:
    other = Notifier.from_environment({"NOTIFY_SOCKET": "@x", "WATCHDOG_USEC": "500000", "WATCHDOG_PID": "1"})
    mine = Notifier.from_environment({"NOTIFY_SOCKET": "@x", "WATCHDOG_USEC": "500000",
                                      "WATCHDOG_PID": str(os.getpid())})
    try:
        assert other.watchdog_interval_s is None and mine.watchdog_interval_s == 0.25
    finally:
        other.close()
        mine.close()
