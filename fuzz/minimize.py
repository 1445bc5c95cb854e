"""Shrink a failing input while it fails the same way (same signature): `python -m fuzz.minimize TARGET IN OUT`.

Delta debugging over byte chunks (halves, quarters, ... single bytes), within a time budget. Slow, memory and
hang inputs are not shrunk: their size is part of what makes them fail.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from fuzz.oracles import run_one
from fuzz.registry import Target, all_targets

NOT_SHRUNK = ("slow", "memory", "hang", "crash")


def minimize(target: Target, data: bytes, seconds: float = 20.0) -> bytes:
    signature = run_one(target, data).signature
    if signature.split(":", 1)[0] in NOT_SHRUNK or not run_one(target, data).failed:
        return data
    deadline = time.monotonic() + seconds
    chunk = max(1, len(data) // 2)
    while chunk >= 1 and time.monotonic() < deadline:
        start, shrunk = 0, False
        while start < len(data) and time.monotonic() < deadline:
            candidate = data[:start] + data[start + chunk:]
            if candidate and run_one(target, candidate).signature == signature:
                data, shrunk = candidate, True
            else:
                start += chunk
        if not shrunk:
            chunk //= 2
    return data


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m fuzz.minimize", description=__doc__.splitlines()[0])
    parser.add_argument("target")
    parser.add_argument("input", type=Path)
    parser.add_argument("output", type=Path)
    parser.add_argument("--seconds", type=float, default=20.0)
    args = parser.parse_args(argv)
    data = args.input.read_bytes()
    small = minimize(all_targets()[args.target], data, args.seconds)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_bytes(small)
    print(f"{args.input}: {len(data):,} -> {len(small):,} bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
