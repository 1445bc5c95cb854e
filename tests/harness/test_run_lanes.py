"""`make test`'s two lanes: a failure in either fails the run, and the background lane's output is shown."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest

from run_lanes import run_lanes


@pytest.fixture
def project(tmp_path: Path) -> Path:
    (tmp_path / "pytest.ini").write_text("[pytest]\naddopts = -ra -p no:cacheprovider\n")
    (tmp_path / "test_good.py").write_text("def test_good():\n    assert True\n")
    (tmp_path / "test_bad.py").write_text("def test_bad():\n    assert 1 == 2, 'the background lane failed'\n")
    (tmp_path / "test_skip.py").write_text(
        "import pytest\n\ndef test_skip():\n    pytest.skip('qemu is not installed here')\n")
    return tmp_path


@pytest.fixture(autouse=True)
def keep_sigterm() -> object:
    previous = signal.getsignal(signal.SIGTERM)  # run_lanes installs its own handler
    yield
    signal.signal(signal.SIGTERM, previous)


def test_both_lanes_passing_pass_and_the_background_skips_are_printed(
        project: Path, capfd: pytest.CaptureFixture[str]) -> None:
    assert run_lanes(["test_skip.py"], ["test_good.py"], cwd=project) == 0
    out = capfd.readouterr().out
    assert "background lane (pytest test_skip.py): exit 0" in out and "qemu is not installed here" in out


def test_a_failing_background_lane_fails_the_run_and_its_output_is_shown(
        project: Path, capfd: pytest.CaptureFixture[str]) -> None:
    assert run_lanes(["test_bad.py"], ["test_good.py"], cwd=project) == 1
    assert "the background lane failed" in capfd.readouterr().out


def test_a_failing_foreground_lane_fails_the_run(project: Path) -> None:
    assert run_lanes(["test_good.py"], ["test_bad.py"], cwd=project) == 1
