"""The campaign: every target in turn for its share of the time, then every finding confirmed and kept.

    python -m fuzz [--seconds S] [--targets a,b] [--engine auto|atheris|mutate] [--list]

Each target runs in its own worker process (numba targets with NUMBA_BOUNDSCHECK=1 and a cache of their own);
a worker that libFuzzer ends on a hang, an out-of-memory or a native crash is restarted for the rest of its
time, its artifact recorded. Then every failing input is replayed uninstrumented (`fuzz.replay`), minimized
(`fuzz.minimize`) and written to tests/fuzz_corpus/<target>/, one file per signature; the slowest inputs are
re-timed uninstrumented too. The report has, per target: inputs tried, typed errors, untyped exceptions,
misdecodes, hangs, slow inputs, the slowest input per KiB and peak memory; its last line is one JSON object.
Exit status 1 when anything failed.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from fuzz.minimize import NOT_SHRUNK
from fuzz.oracles import FAILURE_KINDS, MS_PER_KB, ROOT
from fuzz.registry import Target, all_targets

CORPUS_OUT = ROOT / "tests" / "fuzz_corpus"
DEFAULT_SECONDS = 600.0
REPLAY_HANG_S = 60.0
REPLAY_BATCH_S = 600.0
MIN_SHARE_S = 5.0
OVERHEAD_S = 6.0
"""About what a target costs beyond its fuzzing time here: worker start-up (instrumented imports), replays."""
START_GRACE_S = 300.0
"""Beyond its share, a worker may take this long (a first numba compile under bounds checks)."""


def engine_available() -> tuple[str, str]:
    """(engine, why): atheris where it imports, else the mutation engine and the reason."""
    try:
        import atheris  # noqa: F401
    except ImportError as exc:
        return "mutate", f"atheris is not installed ({exc}); mutation engine without coverage"
    return "atheris", "atheris (coverage-guided libFuzzer)"


def write_dictionary(path: Path, tokens: tuple[bytes, ...]) -> Path | None:
    if not tokens:
        return None
    lines = ['"' + "".join(chr(b) if 32 <= b < 127 and b not in (34, 92) else f"\\x{b:02x}" for b in token) + '"'
             for token in tokens]
    path.write_text("\n".join(lines) + "\n")
    return path


def worker_env(target: Target) -> dict[str, str]:
    env = {**os.environ, "PYTHONFAULTHANDLER": "1"}
    if target.numba:
        from daemon.core import jit

        env["NUMBA_BOUNDSCHECK"] = "1"
        env["ATLASCAR2_CACHE_DIR"] = str(jit.default_bases()[0].parent / "boundscheck")
    return env


def run_target(target: Target, seconds: float, workdir: Path, engine: str) -> dict[str, Any]:
    """Fuzz one target for `seconds` (restarting a worker libFuzzer ended early); its merged stats."""
    run_dir = workdir / "run" / target.name
    shutil.rmtree(run_dir, ignore_errors=True)
    seed_dir, corpus = workdir / "seeds" / target.name, workdir / "corpus" / target.name
    shutil.rmtree(seed_dir, ignore_errors=True)
    seed_dir.mkdir(parents=True)
    for seed in target.seeds():
        (seed_dir / hashlib.sha1(seed).hexdigest()).write_bytes(seed[:target.max_len])
    dictionary = write_dictionary(workdir / f"{target.name}.dict", target.dictionary)
    merged: dict[str, Any] = {}
    end = time.monotonic() + seconds
    for attempt in range(5):
        left = end - time.monotonic()
        if left < 2 and attempt:
            break
        part = run_dir / f"part{attempt}"
        command = [sys.executable, "-m", "fuzz.worker", target.name, "--seconds", f"{max(left, 2):.1f}",
                   "--workdir", str(part), "--engine", engine, "--corpus", str(corpus), "--seeds", str(seed_dir)]
        if dictionary is not None:
            command += ["--dict", str(dictionary)]
        part.mkdir(parents=True)
        with (part / "worker.log").open("wb") as log:
            try:
                subprocess.run(command, cwd=ROOT, env=worker_env(target), stdout=log, stderr=subprocess.STDOUT,
                               timeout=left + START_GRACE_S, check=False)
            except subprocess.TimeoutExpired:
                _note(part, "hang", f"Hang: the worker ran {START_GRACE_S:g} s past its time")
        stats = _read_stats(part)
        _collect_artifacts(part)
        merged = _merge(merged, stats)
        if stats.get("done"):
            break
    merged["failure_dirs"] = sorted(str(p / "failures") for p in run_dir.glob("part*"))
    merged["slow_dirs"] = sorted(str(p / "slow") for p in run_dir.glob("part*"))
    return merged


def _read_stats(part: Path) -> dict[str, Any]:
    try:
        return dict(json.loads((part / "stats.json").read_text()))
    except (OSError, ValueError):
        return {"inputs": 0, "failures": {}}


def _note(part: Path, kind: str, error: str) -> None:
    stats = _read_stats(part)
    stats.setdefault("failures", {})[f"{kind}::worker"] = {"count": 1, "detail": {"kind": kind, "error": error},
                                                            "files": []}
    stats[kind] = stats.get(kind, 0) + 1
    (part / "stats.json").write_text(json.dumps(stats))


def _collect_artifacts(part: Path) -> None:
    """libFuzzer's own artifacts (timeout-, oom-, crash-, leak-): the worker died on them; record each."""
    kinds = {"timeout": "hang", "oom": "memory", "crash": "crash", "leak": "memory", "slow-unit": "slow"}
    for path in sorted((part / "failures").glob("*-*")):
        prefix = path.name.split("-", 1)[0]
        if prefix in kinds and not path.name.endswith(".bin"):
            _note(part, kinds[prefix], f"libFuzzer {prefix}: {path.name}")


def _merge(total: dict[str, Any], part: dict[str, Any]) -> dict[str, Any]:
    out = dict(total)
    for key in ("inputs", "ok", "typed", "seconds", *FAILURE_KINDS):
        out[key] = round(total.get(key, 0) + part.get(key, 0), 3)
    for key in ("peak_traced_bytes", "max_rss_mb", "slowest_ms_per_kb"):
        out[key] = max(total.get(key, 0), part.get(key, 0))
    failures = {**total.get("failures", {})}
    for signature, entry in part.get("failures", {}).items():
        failures[signature] = {**entry, "count": failures.get(signature, {}).get("count", 0) + entry["count"]}
    out["failures"] = failures
    out["engine"] = part.get("engine", total.get("engine"))
    out["done"] = part.get("done", False)
    return out


def confirm(target: Target, stats: dict[str, Any], write: bool) -> dict[str, Any]:
    """Replay findings and the slowest inputs uninstrumented; minimize and keep the real failures."""
    candidates = [p for d in stats["failure_dirs"] for p in sorted(Path(d).glob("*")) if p.is_file()]
    slow = [p for d in stats["slow_dirs"] for p in sorted(Path(d).glob("*.bin"))]
    results = _replay(target, candidates + slow) if candidates or slow else []
    confirmed: dict[str, dict[str, Any]] = {}
    slowest = 0.0
    peak = 0
    for result in results:
        slowest = max(slowest, float(result["ms_per_kb"]) if not result["failed"] else 0.0)
        peak = max(peak, int(result["peak_bytes"]))
        if result["failed"]:
            confirmed.setdefault(str(result["signature"]), result)
    kept = []
    for signature, result in confirmed.items():
        name = f"{result['kind']}-{hashlib.sha1(signature.encode()).hexdigest()[:10]}.bin"
        out = CORPUS_OUT / target.name / name
        if write and not out.exists():
            out.parent.mkdir(parents=True, exist_ok=True)
            if result["kind"] in NOT_SHRUNK:  # their size is part of the failure; a hang would hang the minimizer
                shutil.copyfile(str(result["file"]), out)
            else:
                with contextlib.suppress(subprocess.TimeoutExpired):  # then kept as found
                    subprocess.run([sys.executable, "-m", "fuzz.minimize", target.name, str(result["file"]),
                                    str(out)], cwd=ROOT, env=worker_env(target), capture_output=True, timeout=120,
                                   check=False)
                if not out.exists():
                    shutil.copyfile(str(result["file"]), out)
        kept.append({"signature": signature, "error": result["error"], "where": result["where"],
                     "file": str(out.relative_to(ROOT)) if write else str(result["file"])})
    unconfirmed = sum(1 for s in stats["failures"] if s.split(":", 1)[0] in ("slow",)) - sum(
        1 for s in confirmed if s.startswith("slow"))
    return {"confirmed": kept, "slowest_uninstrumented_ms_per_kb": round(slowest, 3), "replay_peak_bytes": peak,
            "unconfirmed_slow": max(0, unconfirmed)}


def _replay(target: Target, paths: list[Path]) -> list[dict[str, Any]]:
    """Each input's uninstrumented outcome. libFuzzer's artifacts (hangs, crashes) run one per process, bounded
    in time; the rest in one process (their imports and kernels load once)."""
    artifacts = [p for p in paths if not p.name.endswith(".bin")]
    results = []
    for batch, timeout in [*(([p], REPLAY_HANG_S) for p in artifacts), ([p for p in paths if p not in artifacts],
                                                                         REPLAY_BATCH_S)]:
        if not batch:
            continue
        command = [sys.executable, "-m", "fuzz.replay", target.name, *map(str, batch)]
        try:
            run = subprocess.run(command, cwd=ROOT, env=worker_env(target), capture_output=True, text=True,
                                 timeout=timeout, check=False)
            out, why = run.stdout, run.stderr[-300:]
        except subprocess.TimeoutExpired as exc:
            out = exc.stdout.decode() if isinstance(exc.stdout, bytes) else (exc.stdout or "")
            why = f"Hang: no answer in {timeout:g} s"
        done = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
        results += done
        for path in batch[len(done):len(done) + 1]:  # the replay died or hung on this input
            kind = "hang" if why.startswith("Hang") else "crash"
            results.append({"file": str(path), "kind": kind, "error": why, "where": "", "failed": True,
                            "signature": f"{kind}::{target.name}", "ms_per_kb": 0.0, "peak_bytes": 0})
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m fuzz", description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=float(os.environ.get("FUZZ_SECONDS", DEFAULT_SECONDS)),
                        help="the whole campaign's time, split evenly over the targets (env FUZZ_SECONDS; 600)")
    parser.add_argument("--targets", default="", help="comma-separated target names (default: all)")
    parser.add_argument("--engine", choices=("auto", "atheris", "mutate"), default="auto")
    parser.add_argument("--workdir", type=Path, default=None, help="default $ATLASCAR2_CACHE_DIR/fuzz or .cache/fuzz")
    parser.add_argument("--no-write", action="store_true", help="do not add findings to tests/fuzz_corpus")
    parser.add_argument("--list", action="store_true", help="list the targets and exit")
    args = parser.parse_args(argv)
    targets = all_targets()
    if args.list:
        for name, t in targets.items():
            print(f"{name:<24} {'numba ' if t.numba else '      '}{t.description}")
        return 0
    chosen = [targets[name] for name in args.targets.split(",") if name] if args.targets else list(targets.values())
    engine, why = engine_available() if args.engine == "auto" else (args.engine, args.engine)
    workdir = args.workdir or Path(os.environ.get("ATLASCAR2_CACHE_DIR", ROOT / ".cache")) / "fuzz"
    print(f"fuzz: {len(chosen)} targets, {args.seconds:g} s in all (about {args.seconds / len(chosen):.0f} s each, "
          f"start-up and replays included), engine: {why}", flush=True)
    started = time.monotonic()
    report: dict[str, Any] = {}
    for index, target in enumerate(chosen):
        # Each target gets an even share of what is left, so start-up, compiling and replays stay in the budget.
        left = args.seconds - (time.monotonic() - started)
        share = max(MIN_SHARE_S, left / (len(chosen) - index) - OVERHEAD_S)
        stats = run_target(target, share, workdir, engine)
        stats.update(confirm(target, stats, write=not args.no_write))
        report[target.name] = stats
        _print_row(target.name, stats)
    return _summary(report, engine, time.monotonic() - started, args.seconds)


HEADER = (f"{'target':<24}{'inputs':>10}{'typed':>11}{'untyped':>8}{'misdec':>7}{'hang':>5}{'slow':>5}{'mem':>4}"
          f"{'slowest ms/KiB':>15}{'peak MiB':>9}{'rss MiB':>8}")


def _print_row(name: str, stats: dict[str, Any]) -> None:
    if not getattr(_print_row, "header", False):
        print(HEADER)
        _print_row.header = True  # type: ignore[attr-defined]
    failed = {kind: sum(1 for c in stats["confirmed"] if c["signature"].startswith(kind + ":")) for kind in
              FAILURE_KINDS}
    print(f"{name:<24}{stats.get('inputs', 0):>10,}{stats.get('typed', 0):>11,}{failed['untyped']:>8}"
          f"{failed['misdecode']:>7}{failed['hang']:>5}{failed['slow']:>5}{failed['memory'] + failed['crash']:>4}"
          f"{stats['slowest_uninstrumented_ms_per_kb']:>15.3f}"
          f"{max(stats.get('peak_traced_bytes', 0), stats['replay_peak_bytes']) / 2**20:>9.1f}"
          f"{stats.get('max_rss_mb', 0):>8.0f}", flush=True)
    for finding in stats["confirmed"]:
        print(f"  {finding['signature']}  {finding['error'][:100]}  -> {finding['file']}")


def _summary(report: dict[str, Any], engine: str, elapsed: float, budget: float) -> int:
    failures = sum(len(stats["confirmed"]) for stats in report.values())
    line = {
        "fuzz": "campaign", "engine": engine, "seconds": round(elapsed, 1), "budget_s": budget,
        "targets": len(report), "inputs": sum(stats.get("inputs", 0) for stats in report.values()),
        "typed_errors": sum(stats.get("typed", 0) for stats in report.values()),
        "failures": failures, "limit_ms_per_kb": MS_PER_KB,
        "slowest_ms_per_kb": max((s["slowest_uninstrumented_ms_per_kb"] for s in report.values()), default=0.0),
        "peak_traced_mib": round(max((max(s.get("peak_traced_bytes", 0), s["replay_peak_bytes"]) for s in
                                      report.values()), default=0) / 2**20, 1),
        "max_rss_mib": max((s.get("max_rss_mb", 0) for s in report.values()), default=0),
        "per_target": {name: {"inputs": s.get("inputs", 0), "typed": s.get("typed", 0),
                              "failures": [c["signature"] for c in s["confirmed"]],
                              "slowest_ms_per_kb": s["slowest_uninstrumented_ms_per_kb"],
                              "peak_traced_mib": round(max(s.get("peak_traced_bytes", 0), s["replay_peak_bytes"])
                                                       / 2**20, 1), "max_rss_mib": s.get("max_rss_mb", 0)}
                       for name, s in report.items()},
    }
    print(json.dumps(line))
    return 1 if failures else 0
