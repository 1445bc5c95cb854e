"""The numba cache directory: fingerprinted by the sources, several kept, never one in use removed, optional."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numba
import pytest

from daemon.core import jit


@pytest.fixture(autouse=True)
def _restore_cache_choice() -> Iterator[None]:
    """configure_cache_dir changes process-wide state: numba's CACHE_DIR and the held lock file."""
    saved = (jit._cache_dir, jit._resolved, jit._in_use, numba.config.CACHE_DIR)
    jit._in_use = None  # so that configure_cache_dir does not close the suite's own lock
    yield
    if jit._in_use is not None and jit._in_use is not saved[2]:
        jit._in_use.close()
    jit._cache_dir, jit._resolved, jit._in_use, numba.config.CACHE_DIR = saved


def fingerprint_dirs(base: Path, names: list[str], start_mtime: float = 1_000_000.0) -> list[Path]:
    """Fingerprint directories with increasing modification times, in the order given (last is newest)."""
    made = []
    for index, name in enumerate(names):
        entry = base / f"{jit.PREFIX}{name}"
        entry.mkdir(parents=True)
        (entry / "kernel.nbi").write_text("index")
        os.utime(entry, (start_mtime + index, start_mtime + index))
        made.append(entry)
    return made


def test_cache_lives_under_a_source_fingerprint_and_is_marked_used(tmp_path: Path) -> None:
    chosen = jit.configure_cache_dir(tmp_path)
    assert chosen == tmp_path / f"src-{jit.source_fingerprint()}" and chosen.is_dir()
    assert str(chosen) == numba.config.CACHE_DIR
    assert time.time() - chosen.stat().st_mtime < 60


def test_fingerprint_is_stable_and_changes_with_the_sources(monkeypatch: pytest.MonkeyPatch) -> None:
    first = jit.source_fingerprint()
    assert first == jit.source_fingerprint() and len(first) == 16
    monkeypatch.setattr(jit, "_PACKAGES", ("planner",))
    assert jit.source_fingerprint() != first


def test_the_most_recently_used_fingerprints_are_kept_and_older_ones_removed(tmp_path: Path) -> None:
    dirs = fingerprint_dirs(tmp_path, ["a", "b", "c", "d", "e", "f"])
    removed = jit.prune(tmp_path, keep_count=4)
    assert sorted(removed) == sorted(dirs[:2])
    assert [d.exists() for d in dirs] == [False, False, True, True, True, True]
    (tmp_path / "not-a-fingerprint").mkdir()
    assert sorted(jit.prune(tmp_path, keep_count=1)) == sorted(dirs[2:5])
    assert (tmp_path / "not-a-fingerprint").is_dir() and dirs[5].exists()


def test_a_fingerprint_in_use_by_a_live_process_is_never_removed(tmp_path: Path) -> None:
    old, newer = fingerprint_dirs(tmp_path, ["old", "newer"])
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys; from pathlib import Path; from daemon.core import jit; "
         "h = jit.hold(Path(sys.argv[1])); print('held' if h else 'failed', flush=True); sys.stdin.read()",
         str(old)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        assert jit.prune(tmp_path, keep_count=0) == [newer]
        assert old.exists()
    finally:
        holder.communicate("", timeout=30)
    assert jit.prune(tmp_path, keep_count=0) == [old]  # its process has ended: the lock went with it


def test_configuring_keeps_other_checkouts_fingerprints(tmp_path: Path) -> None:
    other = fingerprint_dirs(tmp_path, ["0000000000000000"])[0]
    chosen = jit.configure_cache_dir(tmp_path)
    assert other.exists() and chosen is not None and chosen != other


def test_unwritable_directory_means_no_cache(tmp_path: Path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    assert jit.configure_cache_dir(blocker / "cache") is None
    assert jit.cache_dir() is None
