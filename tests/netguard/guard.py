"""Refuse every connect, bind or send to an address that is not loopback.

Installed by `tests/conftest.py` for the test process, and by `sitecustomize.py` beside this file for every
Python subprocess a test starts (the directory is put on PYTHONPATH). A refused attempt raises
`NetworkGuardViolation` (not an OSError, so reconnect loops cannot mistake it for a refused connection) and is
recorded, so the test fails even where the code under test swallows exceptions.
"""

from __future__ import annotations

import ipaddress
import socket

_LOCAL_NAMES = {"localhost", "localhost.localdomain", "ip6-localhost"}
_LOCAL_FAMILIES = {getattr(socket, name) for name in ("AF_UNIX", "AF_CAN", "AF_NETLINK", "AF_PACKET")
                   if hasattr(socket, name)}
violations: list[str] = []


class NetworkGuardViolation(BaseException):
    """A test tried to reach a non-loopback address."""


def is_loopback(host: object) -> bool:
    if not isinstance(host, str):
        return False
    if host in _LOCAL_NAMES:
        return True
    try:
        return ipaddress.ip_address(host.split("%", 1)[0]).is_loopback
    except ValueError:
        return False


def check(sock: socket.socket, address: object, action: str) -> None:
    if sock.family in _LOCAL_FAMILIES:
        return
    host = address[0] if isinstance(address, tuple) and address else address
    if not is_loopback(host):
        message = f"network guard: {action} to {address!r} refused; tests may only use 127.0.0.1 / ::1"
        violations.append(message)
        raise NetworkGuardViolation(message)


_installed = False


def install() -> None:
    global _installed
    if _installed:
        return
    _installed = True
    cls = socket.socket
    original_connect, original_connect_ex, original_bind = cls.connect, cls.connect_ex, cls.bind
    original_sendto = cls.sendto

    def connect(self: socket.socket, address: object) -> None:
        check(self, address, "connect")
        return original_connect(self, address)

    def connect_ex(self: socket.socket, address: object) -> int:
        check(self, address, "connect")
        return original_connect_ex(self, address)

    def bind(self: socket.socket, address: object) -> None:
        check(self, address, "bind")
        return original_bind(self, address)

    def sendto(self: socket.socket, data: bytes, *args: object) -> int:
        check(self, args[-1], "sendto")
        return original_sendto(self, data, *args)

    cls.connect, cls.connect_ex, cls.bind, cls.sendto = connect, connect_ex, bind, sendto  # type: ignore[method-assign]
