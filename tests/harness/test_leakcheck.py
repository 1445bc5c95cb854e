"""The end-of-session leak check fails a run whose tests left threads or processes, naming the test."""

from __future__ import annotations

import contextlib
import os
import signal
from pathlib import Path

import pytest

pytest_plugins = ("pytester",)
TESTS = Path(__file__).resolve().parents[1]


def run_inner(pytester: pytest.Pytester, source: str) -> pytest.RunResult:
    pytester.makepyfile(test_inner=source)
    pytester.syspathinsert(TESTS)
    return pytester.runpytest_subprocess("-p", "leakcheck", "-p", "no:cacheprovider", timeout=120)


def test_a_thread_and_a_process_left_running_fail_the_session(pytester: pytest.Pytester, tmp_path: Path) -> None:
    pid_file = tmp_path / "child.pid"
    result = run_inner(pytester, f'''
import subprocess, threading, time
from pathlib import Path

def test_clean():
    pass

def test_leaves_a_thread():
    threading.Thread(target=time.sleep, args=(60,), name="forgotten-worker", daemon=True).start()

def test_leaves_a_process():
    child = subprocess.Popen(["sleep", "60"])
    Path({str(pid_file)!r}).write_text(str(child.pid))
''')
    try:
        assert result.ret == pytest.ExitCode.TESTS_FAILED
        result.stdout.fnmatch_lines(["*leak check failed*",
                                     "*child process * (sleep 60), first seen after "
                                     "test_inner.py::test_leaves_a_process",
                                     "*thread 'forgotten-worker'*first seen after test_inner.py::test_leaves_a_thread"])
        result.assert_outcomes(passed=3)  # the tests themselves passed: only the session fails
    finally:
        if pid_file.exists():
            with contextlib.suppress(ProcessLookupError):
                os.kill(int(pid_file.read_text()), signal.SIGKILL)


def test_what_stops_in_time_is_not_a_leak(pytester: pytest.Pytester) -> None:
    result = run_inner(pytester, '''
import subprocess, threading, time

def test_joins_late():
    threading.Thread(target=time.sleep, args=(1.0,), daemon=True).start()  # ends within the grace period

def test_waits_for_its_child():
    subprocess.run(["true"], check=True)
''')
    assert result.ret == pytest.ExitCode.OK
    assert "leak check failed" not in result.stdout.str()
