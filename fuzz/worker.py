"""One target for a while, in its own process: `python -m fuzz.worker TARGET --seconds S --workdir DIR`.

Engines: `atheris` (coverage-guided libFuzzer over instrumented Python: the project, PyYAML, python-can,
cantools), or `mutate` (a mutation engine that keeps inputs reaching new outcomes) where atheris does not
install. Every input is run through the oracles; a failure is recorded, its input kept (one per signature),
and the campaign goes on, so one run finds every defect class rather than the first. Stats go to
DIR/stats.json every few seconds and at the end (libFuzzer may end the process on a hang or an OOM).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import resource
import signal
import sys
import time
from pathlib import Path
from typing import Any

# Modules that define numba kernels: numba compiles their functions from bytecode, so they are never
# instrumented (an atheris hook inside a kernel would not compile). Their Python wrappers go uninstrumented.
NOT_INSTRUMENTED = ["drivers.sick.ldmrs.scan", "drivers.sick.lms.kernels", "planner.freespace", "planner.kernels",
                    "planner.fusion", "planner.geometry", "planner.azimuth", "daemon.core.jit"]
INSTRUMENTED = ["daemon", "drivers", "planner", "sim", "fuzz.targets", "yaml", "can", "cantools", "json"]
SLOW_SUSPECT = 4.0
"""Under instrumentation Python runs slower: inputs over this many times the limit are kept to be re-timed."""
MEMORY_SAMPLE = 32
"""One input in this many runs with tracemalloc (it slows allocation down)."""


class Worker:
    def __init__(self, name: str, seconds: float, workdir: Path, engine: str) -> None:
        from fuzz.registry import all_targets

        self.target = all_targets()[name]
        self.deadline = time.monotonic() + seconds
        self.workdir = workdir
        self.engine = engine
        from fuzz.oracles import FAILURE_KINDS

        self.stats: dict[str, Any] = {"target": name, "engine": engine, "inputs": 0, "ok": 0, "typed": 0,
                                      **dict.fromkeys(FAILURE_KINDS, 0), "failures": {}, "slowest_ms_per_kb": 0.0,
                                      "slowest_size": 0, "peak_traced_bytes": 0, "max_rss_mb": 0.0, "seconds": 0.0}
        self._started = time.monotonic()
        self._saved = time.monotonic()
        (workdir / "failures").mkdir(parents=True, exist_ok=True)
        (workdir / "slow").mkdir(parents=True, exist_ok=True)
        self._slow_kept = 0

    # ---------------------------------------------------------------------------------------- one input
    def test_one(self, data: bytes) -> str:
        """Run one input through the oracles; returns what it did (a feature for the mutation engine)."""
        from fuzz.oracles import ms_per_kb, run_one, time_limit_s

        if time.monotonic() > self.deadline:
            self.finish()
        stats = self.stats
        stats["inputs"] += 1
        outcome = run_one(self.target, data, trace_memory=stats["inputs"] % MEMORY_SAMPLE == 0)
        stats[outcome.kind] += 1
        stats["typed"] += outcome.absorbed
        stats["peak_traced_bytes"] = max(stats["peak_traced_bytes"], outcome.peak_bytes)
        rate = ms_per_kb(outcome.seconds, len(data))
        if rate > stats["slowest_ms_per_kb"]:
            stats["slowest_ms_per_kb"], stats["slowest_size"] = round(rate, 3), len(data)
            self._keep(self.workdir / "slow" / "slowest.bin", data)
        if outcome.failed:
            self.record(outcome.signature, outcome.as_dict(), data)
        elif outcome.seconds > SLOW_SUSPECT * time_limit_s(len(data)) and self._slow_kept < 20:
            self._slow_kept += 1
            self._keep(self.workdir / "slow" / f"suspect-{self._slow_kept}.bin", data)
        if time.monotonic() - self._saved > 2.0:
            self.save()
        return f"{outcome.kind}:{outcome.error[:40]}"

    def record(self, signature: str, detail: dict[str, Any], data: bytes) -> None:
        failures = self.stats["failures"]
        entry = failures.setdefault(signature, {"count": 0, "detail": detail, "files": []})
        entry["count"] += 1
        if len(entry["files"]) < 3:
            name = f"{detail['kind']}-{hashlib.sha1(data).hexdigest()[:12]}.bin"
            self._keep(self.workdir / "failures" / name, data)
            entry["files"].append(name)
            self.save()

    @staticmethod
    def _keep(path: Path, data: bytes) -> None:
        path.write_bytes(data)

    def save(self) -> None:
        self._saved = time.monotonic()
        self.stats["seconds"] = round(time.monotonic() - self._started, 1)
        self.stats["max_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
        tmp = self.workdir / "stats.json.tmp"
        tmp.write_text(json.dumps(self.stats))
        tmp.replace(self.workdir / "stats.json")

    def finish(self) -> None:
        self.stats["done"] = True
        self.save()
        sys.stdout.flush()
        os._exit(0)  # libFuzzer's loop does not return; its exit handlers have nothing left to do

    # ------------------------------------------------------------------------------------------ engines
    def run_atheris(self, corpus: Path, seed_dir: Path, dictionary: Path | None) -> None:
        import atheris

        from fuzz.oracles import HANG_S

        args = [sys.argv[0], str(corpus), str(seed_dir), f"-timeout={int(HANG_S)}", "-rss_limit_mb=3072",
                f"-max_len={self.target.max_len}", f"-artifact_prefix={self.workdir / 'failures'}/",
                "-print_final_stats=0", "-reload=0", "-use_value_profile=1"]
        if dictionary is not None:
            args.append(f"-dict={dictionary}")
        atheris.Setup(args, self.test_one)
        atheris.Fuzz()

    def run_mutate(self, seed_dir: Path, corpus: Path) -> None:
        from fuzz.engine import Mutator

        mutator = Mutator(self.target.dictionary, self.target.max_len, random.Random(os.getpid()))
        pool = [p.read_bytes() for d in (seed_dir, corpus) for p in sorted(d.iterdir()) if p.is_file()] or [b""]
        seen: set[tuple[str, int]] = set()
        feature = ""
        signal.signal(signal.SIGALRM, _hang)
        from fuzz.oracles import HANG_S

        while True:
            data = mutator.mutate(random.choice(pool), random.choice(pool))
            signal.setitimer(signal.ITIMER_REAL, HANG_S)
            try:
                feature = self.test_one(data)
            except _Hang:
                self.stats["hang"] += 1
                self.record(f"hang::{self.target.name}", {"kind": "hang", "error": f"Hang: over {HANG_S:g} s",
                                                          "where": ""}, data)
            finally:
                signal.setitimer(signal.ITIMER_REAL, 0)
            # No coverage here: an input that gives an outcome not seen before (at its size class) is kept.
            key = (feature, len(data).bit_length())
            if key not in seen and len(pool) < 5000:
                seen.add(key)
                pool.append(data)
                (corpus / hashlib.sha1(data).hexdigest()).write_bytes(data)


class _Hang(BaseException):
    """Raised by the alarm in the middle of an input that runs too long (mutation engine)."""


def _hang(signum: int, frame: object) -> None:
    raise _Hang()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m fuzz.worker")
    parser.add_argument("target")
    parser.add_argument("--seconds", type=float, required=True)
    parser.add_argument("--workdir", type=Path, required=True)
    parser.add_argument("--engine", choices=("atheris", "mutate"), default="atheris")
    parser.add_argument("--corpus", type=Path, required=True)
    parser.add_argument("--seeds", type=Path, required=True)
    parser.add_argument("--dict", type=Path, default=None)
    args = parser.parse_args(argv)
    args.workdir.mkdir(parents=True, exist_ok=True)
    args.corpus.mkdir(parents=True, exist_ok=True)
    if args.engine == "atheris":
        import atheris

        with atheris.instrument_imports(include=INSTRUMENTED, exclude=NOT_INSTRUMENTED):
            import fuzz.targets  # noqa: F401  # the project's modules, imported (and instrumented) here
    worker = Worker(args.target, args.seconds, args.workdir, args.engine)
    _warm(worker, args.seeds)
    worker.deadline = time.monotonic() + args.seconds  # the time is for fuzzing: compiling kernels comes first
    if args.engine == "atheris":
        worker.run_atheris(args.corpus, args.seeds, args.dict)
    else:
        worker.run_mutate(args.seeds, args.corpus)
    worker.finish()
    return 0


def _warm(worker: Worker, seed_dir: Path) -> None:
    """Run a few seeds before the clock matters: imports, numba kernels and caches load outside the figures."""
    from fuzz.oracles import run_one

    for path in sorted(seed_dir.glob("*"))[:3]:
        run_one(worker.target, path.read_bytes())


if __name__ == "__main__":
    sys.exit(main())
