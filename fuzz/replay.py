"""Run inputs again, uninstrumented, through a target's oracles: `python -m fuzz.replay TARGET FILE...`.

One JSON line per file: its outcome (`ok`, `typed`, or a failure kind), the error and where it came from, the
best of three timings, ms per KiB and the traced memory peak. Exit 1 when any input fails. The campaign uses
this to confirm what the instrumented workers found; a person uses it on a crasher from tests/fuzz_corpus.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from fuzz.oracles import judge, ms_per_kb
from fuzz.registry import all_targets


def replay(name: str, paths: list[Path]) -> list[dict[str, object]]:
    target = all_targets()[name]
    if paths:
        judge(target, paths[0].read_bytes(), repeats=1)  # imports and kernels loaded before anything is timed
    out = []
    for path in paths:
        data = path.read_bytes()
        outcome = judge(target, data)
        out.append({"file": str(path), "size": len(data), **outcome.as_dict(), "signature": outcome.signature,
                    "failed": outcome.failed, "ms_per_kb": round(ms_per_kb(outcome.seconds, len(data)), 3)})
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m fuzz.replay", description=__doc__.splitlines()[0])
    parser.add_argument("target", help="target name (python -m fuzz --list)")
    parser.add_argument("files", nargs="+", type=Path)
    args = parser.parse_args(argv)
    results = replay(args.target, args.files)
    for result in results:
        print(json.dumps(result))
    return 1 if any(result["failed"] for result in results) else 0


if __name__ == "__main__":
    sys.exit(main())
