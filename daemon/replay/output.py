"""Where a HIL replay's CAN frames go, and the rule that keeps them off a car's bus.

    output = can_output_for(config, interface="socketcan", channel="vcan0")   # ReplaySetupError for can0
    output = can_output_for(config, serve=("127.0.0.1", 29536))               # virtual bus + socketcand

A replay writes recorded steering, speed and gear frames: onto a real bus they would reach the car's ECUs.
So it plays onto python-can's `virtual` bus (this process; optionally served over socketcand on a loopback
address for a daemon in another process) or a SocketCAN channel named `vcan*`, and nothing else, with no
option to override it.
"""

from __future__ import annotations

from dataclasses import dataclass

from daemon.core.config import AppConfig
from daemon.replay.errors import ReplaySetupError
from drivers.obd2.socketcand.server import is_loopback_address as is_loopback


@dataclass(frozen=True)
class CanOutput:
    """Where the replayed frames go: a python-can bus, and optionally a socketcand server on it."""

    interface: str
    """`virtual` (this process; with `serve` for others) or `socketcan` (a `vcan*` channel)."""
    channel: str
    serve: tuple[str, int] | None = None
    """socketcand endpoint (loopback) serving the bus to other processes."""


def can_output_for(config: AppConfig, *, interface: str | None = None, channel: str | None = None,
                   serve: tuple[str, int] | None = None) -> CanOutput:
    """The CAN output for the daemon's configuration and the command line's choices; ReplaySetupError for a
    bus a replay must not write to (a real SocketCAN bus, a network interface)."""
    can_config = config.can
    if serve is not None:
        if not is_loopback(serve[0]):
            raise ReplaySetupError(f"--socketcand {serve[0]}: replay serves loopback addresses only")
        return CanOutput("virtual", channel or can_config.channel, serve)
    if interface is None and can_config.interface == "socketcand":
        host = str(can_config.host)
        if not is_loopback(host):
            raise ReplaySetupError(f"can.host {host}: replay serves socketcand on loopback only")
        return CanOutput("virtual", channel or can_config.channel, (host, can_config.effective_port))
    interface = interface or can_config.interface
    channel = channel or (can_config.channel if interface == can_config.interface else None)
    if interface == "virtual":
        return CanOutput("virtual", channel or "atlascar2")
    if interface == "socketcan":
        if channel is None or not channel.startswith("vcan"):
            raise ReplaySetupError(
                f"CAN bus socketcan:{channel}: replay plays onto virtual CAN interfaces (vcan*) only, never a real "
                "bus; give --channel vcan0, or --socketcand 127.0.0.1:29536 for a daemon in another "
                "process")
        return CanOutput("socketcan", channel)
    raise ReplaySetupError(f"CAN interface {interface!r}: replay plays onto socketcan (vcan*), virtual or a "
                           "socketcand server on loopback only")
