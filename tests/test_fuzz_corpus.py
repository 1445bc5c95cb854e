"""The fuzz campaign's regression corpus: every input in tests/fuzz_corpus/<target>/ replayed through its target
with the campaign's oracles (docs/fuzzing.md). Each file is an input that once failed (found by `make fuzz`,
minimized, or written for a defect class of issue 11); it must now give only typed errors, decode to what was
sent, and stay within memory. Durations are not asserted here (`python -m fuzz.replay` times them)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))  # the fuzz package lives beside the project's, not installed with it

from fuzz.oracles import memory_limit, run_one  # noqa: E402
from fuzz.registry import all_targets  # noqa: E402

CORPUS = ROOT / "tests" / "fuzz_corpus"
TARGETS = all_targets()
NUMBA = {name for name, target in TARGETS.items() if target.numba}


def corpus() -> list[object]:
    cases = []
    for path in sorted(p for p in CORPUS.glob("*/*") if p.is_file()):
        marks = [pytest.mark.kernel_bounds] if path.parent.name in NUMBA else []
        cases.append(pytest.param(path, id=f"{path.parent.name}/{path.name}", marks=marks))
    return cases


def test_every_corpus_folder_is_a_target() -> None:
    folders = {p.name for p in CORPUS.iterdir() if p.is_dir()}
    assert folders and folders <= set(TARGETS), f"unknown targets: {sorted(folders - set(TARGETS))}"


@pytest.mark.parametrize("path", corpus())
def test_crasher_now_passes(path: Path) -> None:
    data = path.read_bytes()
    target = TARGETS[path.parent.name]
    outcome = run_one(target, data, trace_memory=True)
    assert outcome.kind in ("ok", "typed"), f"{outcome.kind}: {outcome.error} at {outcome.where}"
    assert outcome.peak_bytes <= memory_limit(len(data))
