"""An emulated i-MiEV for tests and replay: broadcast frames from a motion source, OBD-II answers.

Run it in its own process on any python-can bus, e.g.
`python -m drivers.obd2.emulator --interface socketcan --channel vcan0 --speed-kmh 30 --steering-deg -45`.
"""

from drivers.obd2.emulator.broadcaster import ImievBroadcaster
from drivers.obd2.emulator.responder import EcuConfig, ObdResponder, speed_answer
from drivers.obd2.emulator.runner import EcuEmulator

__all__ = ["EcuConfig", "EcuEmulator", "ImievBroadcaster", "ObdResponder", "speed_answer"]
