"""The ECU emulator in its own process, serving its bus over socketcand on a free 127.0.0.1 port: what another
process (the CAN driver, `atlascar2 run`) reads through python-can's `socketcand` interface.

Imported by module name (tests/ is on sys.path), like ports: `from ecu_process import ecu_emulator`.

    with ecu_emulator("--speed-kmh", "36", "--gear", "D") as ecu:
        ...  # can: {interface: socketcand, channel: atlascar2, host: 127.0.0.1, port: ecu.port}
"""

from __future__ import annotations

import re
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CHANNEL = "atlascar2"
"""The bus name the emulator serves (its default `--channel`)."""
_READY = re.compile(rf"emulator ready on virtual:{CHANNEL}; socketcand on 127\.0\.0\.1:(\d+) bus {CHANNEL}$")


@dataclass
class EcuProcess:
    port: int
    process: subprocess.Popen[str]

    def stop(self) -> None:
        """SIGTERM, then SIGKILL if it does not end within 10 s; idempotent."""
        if self.process.poll() is None:
            self.process.terminate()
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()


@contextmanager
def ecu_emulator(*args: str) -> Iterator[EcuProcess]:
    """`python -m drivers.obd2.emulator --serve-socketcand 127.0.0.1:0 ARGS...`, stopped on the way out. Its
    stderr (the summary: frames sent, requests answered, the server's counts) is inherited: pytest shows it
    with a failing test."""
    proc = subprocess.Popen([sys.executable, "-m", "drivers.obd2.emulator", "--serve-socketcand", "127.0.0.1:0",
                             *args], stdout=subprocess.PIPE, stderr=None, text=True, cwd=ROOT)
    emulated = EcuProcess(0, proc)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        ready = _READY.match(line.strip())
        assert ready, line + proc.communicate(timeout=60)[0]
        proc.stdout.close()  # nothing more comes on stdout
        emulated.port = int(ready.group(1))
        yield emulated
    finally:
        emulated.stop()
        if proc.stdout is not None:
            proc.stdout.close()
