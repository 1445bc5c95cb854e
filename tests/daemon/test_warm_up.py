"""`atlascar2 warm-up`: every kernel on a daemon path is compiled (or loaded) at once, and said so."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.timeout(300)
def test_warm_up_compiles_the_decoders_and_the_planning_kernels() -> None:
    run = subprocess.run([sys.executable, "-m", "daemon.cli", "warm-up"], capture_output=True, text=True,
                         timeout=280, cwd=ROOT)
    assert run.returncode == 0, run.stderr
    out = run.stdout
    for step in ("LMS1xx scan decoder", "LD-MRS scan decoder", "fusion, free space and planner", "warm-up done"):
        assert step in out, out
    for kernel in ("lms.kernels.tokenize_cola_a", "lms.kernels.copy_channel_values", "ldmrs.scan._convert",
                   "sick.timesync_kernels.observe_sample",
                   "planner.fusion._fuse_polar", "planner.freespace._mark_rays", "planner.kernels.evaluate_swept",
                   "planner.kernels.evaluate_thesis"):
        assert kernel in out, out
