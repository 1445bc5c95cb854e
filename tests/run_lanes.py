"""`make test`'s runner: the whole suite in two pytest processes at once, so that CI fits on 2 slow cores.

The harness lane (`tests/harness`: the qemu VM with the SocketCAN tests in a TCG guest, the bounds-checked re-run
of the kernels, the leak check's own sessions; mostly one busy core in subprocesses for two to three minutes)
runs in the background while every other test runs in the foreground; each lane is a complete pytest session
with its own session-end leak check. The harness lane's output goes to a log printed when it ends (all of it
when it failed), and the exit status is that of the first lane that failed. With arguments, this is one plain
`pytest ARGS`: `make test PYTEST_ARGS='tests/sick -x'` behaves as before.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PYTEST = [sys.executable, "-X", "faulthandler", "-m", "pytest"]
BACKGROUND = ["tests/harness"]
FOREGROUND = ["tests", "--ignore=tests/harness"]


def _summary(log: str) -> str:
    """pytest's short summary (skip reasons included: a lane that skipped must say why) and its last line."""
    marker = log.rfind("short test summary info")
    if marker >= 0:
        return log[log.rfind("\n", 0, marker) + 1:].rstrip()
    lines = [line for line in log.splitlines() if line.strip()]
    return lines[-1] if lines else "(no output)"


def run_lanes(background_args: list[str] = BACKGROUND, foreground_args: list[str] = FOREGROUND,
              cwd: Path = REPO) -> int:
    env = dict(os.environ, PYTHONFAULTHANDLER="1")
    with tempfile.NamedTemporaryFile("w+", prefix="atlascar2-harness-lane-", suffix=".log", delete=False) as log:
        log_path = Path(log.name)
    print(f"run_lanes: pytest {' '.join(background_args)} in the background (log {log_path}), "
          f"pytest {' '.join(foreground_args)} here", flush=True)
    started = time.monotonic()
    with log_path.open("w") as sink:
        # Own process group: an interrupted run stops qemu too, not only the pytest that started it.
        background = subprocess.Popen([*PYTEST, *background_args], cwd=cwd, env=env, stdout=sink,
                                      stderr=subprocess.STDOUT, start_new_session=True)
    # SIGTERM (a CI timeout, make interrupted) unwinds like Ctrl-C, so the background lane is stopped too.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(128 + signal.SIGTERM))
    try:
        main_code = subprocess.call([*PYTEST, *foreground_args], cwd=cwd, env=env)
        background_code = background.wait()
    except BaseException:
        os.killpg(background.pid, signal.SIGTERM)
        background.wait()
        raise
    output = log_path.read_text(errors="replace")
    log_path.unlink()
    elapsed = time.monotonic() - started
    print(f"\n==== background lane (pytest {' '.join(background_args)}): exit {background_code} after {elapsed:.0f} s")
    # Exit 5 is pytest's "no tests collected": a lane that ran nothing has not passed either.
    print(output if background_code != 0 else _summary(output), flush=True)
    return main_code or background_code


def main(argv: list[str]) -> int:
    if argv:
        return subprocess.call([*PYTEST, *argv], cwd=REPO, env=dict(os.environ, PYTHONFAULTHANDLER="1"))
    return run_lanes()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
