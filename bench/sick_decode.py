"""Benchmark: SICK telegram decoding and stream framing.

Decode = one telegram's bytes to filled float arrays: ranges (m), angles (rad), validity; RSSI where present;
for the LD-MRS also x, y, z. Timed per call (perf_counter_ns) for
- a 541-value CoLa-A `sSN LMDscandata` (budget 30 us),
- a 541-value CoLa-B `sSN LMDscandata` (budget 10 us),
- a 740-point LD-MRS scan 0x2202 (budget 15 us),
each against a straightforward pure-Python decode of the same telegram in the same run (`lms_reference`,
`ldmrs_reference`). Framing = feeding a long stream (the telegrams back to back, 4 KiB reads) through each
framer and cutting every telegram out; MB/s and telegrams/s (`cola-b-client`: the CoLa-B framer as the LMS client
makes it, with the compiled checksum).

Inputs are the real captures in ../shared/data/sick where present, else synthetic telegrams of the same size
(`"source"` in the JSON line says which). The process is pinned to one core where the OS allows it.

    .venv/bin/python bench/sick_decode.py [--quick]
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import math
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from drivers.sick.lms.framing import frame, make_framer  # noqa: E402
from drivers.sick.lms.reference import reference_decode  # noqa: E402
from drivers.sick.lms.scan import decode_scan, encode_scan, make_scan_telegram  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "sick"
BUDGET_US = {"cola_a_541": 30.0, "cola_b_541": 10.0, "ldmrs_740": 15.0, "ldmrs_740_tilt": 15.0}


def lms_payloads() -> tuple[bytes, bytes, str]:
    """(CoLa-A payload, CoLa-B payload, source) with 541 values each."""
    colaa = DATA / "lms1xx_colaa_ssn.txt"
    colab = DATA / "lms111_colab_20210302.json"
    if colaa.exists() and colab.exists():
        from drivers.sick.capture import read_capture_chunks

        b = next(chunk[8:-1] for _, chunk in read_capture_chunks(colab, "wireshark-json")
                 if chunk[8:24] == b"sSN LMDscandata ")
        return colaa.read_bytes().strip(), b, "capture"
    rng = np.random.default_rng(1)
    telegram = make_scan_telegram(rng.uniform(0.0, 30.0, 541))
    return encode_scan(telegram, "cola-a"), encode_scan(telegram, "cola-b"), "synthetic"


def ldmrs_body() -> tuple[bytes, str] | None:
    try:
        from drivers.sick.ldmrs import codec as ldmrs  # noqa: F401
    except ImportError:
        return None
    log = DATA / "ldmrs_20120921-200352.hexlog"
    if log.exists():
        from drivers.sick.ldmrs.codec import LdmrsFramer

        framer = LdmrsFramer()
        for line in log.read_text().split():
            framer.feed(bytes.fromhex(line))
        for f in framer.frames_available():
            if f.data_type == 0x2202 and len(f.body) == 44 + 740 * 10 and int.from_bytes(f.body[:2], "little") == 1575:
                return f.body, "capture"
    from drivers.sick.ldmrs.synthetic import synthetic_scan_body

    return synthetic_scan_body(1), "synthetic"


def time_calls(fn: Callable[[], Any], seconds: float, min_calls: int = 200) -> dict[str, float]:
    for _ in range(20):
        fn()  # warm-up: JIT, caches
    samples: list[int] = []
    deadline = time.perf_counter() + seconds
    while time.perf_counter() < deadline or len(samples) < min_calls:
        t0 = time.perf_counter_ns()
        fn()
        samples.append(time.perf_counter_ns() - t0)
    samples.sort()
    n = len(samples)
    return {"p50_us": samples[n // 2] / 1000, "p99_us": samples[min(n - 1, int(n * 0.99))] / 1000,
            "mean_us": statistics.fmean(samples) / 1000, "calls": n}


def framer_throughput(kind: str, telegrams: list[bytes], seconds: float) -> dict[str, float]:
    stream = b"".join(telegrams)
    chunks = [stream[i:i + 4096] for i in range(0, len(stream), 4096)]

    def one_pass() -> int:
        if kind == "ldmrs":
            from drivers.sick.ldmrs.codec import LdmrsFramer

            framer: Any = LdmrsFramer()
        elif kind == "cola-b-client":  # the scan client's framer: the compiled checksum
            from drivers.sick.lms.kernels import xor_fold

            framer = make_framer("cola-b", checksum=xor_fold)
        else:
            framer = make_framer(kind)  # type: ignore[arg-type]
        count = 0
        for chunk in chunks:
            framer.feed(chunk)
            while framer.next_frame() is not None:
                count += 1
        return count

    assert one_pass() == len(telegrams)
    passes = 0
    t0 = time.perf_counter()
    while passes < 2 or time.perf_counter() - t0 < seconds:
        one_pass()
        passes += 1
    elapsed = time.perf_counter() - t0
    return {"mb_s": len(stream) * passes / elapsed / 1e6, "telegrams_s": len(telegrams) * passes / elapsed}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="short run (about 3 s)")
    args = parser.parse_args()
    seconds = 0.3 if args.quick else 2.0
    if hasattr(os, "sched_setaffinity"):
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[-1]})

    colaa, colab, source = lms_payloads()
    results: dict[str, Any] = {"bench": "sick_decode", "source": source}
    figures: dict[str, dict[str, float]] = {}
    for key, payload, framing in (("cola_a_541", colaa, "cola-a"), ("cola_b_541", colab, "cola-b")):
        scan = decode_scan(payload, framing)  # type: ignore[arg-type]
        ref = reference_decode(payload, framing)
        assert np.allclose(scan.ranges, ref["ranges_m"]) and scan.valid.tolist() == ref["valid"]
        fast = time_calls(functools.partial(decode_scan, payload, framing), seconds)  # type: ignore[arg-type]
        slow = time_calls(functools.partial(reference_decode, payload, framing), seconds / 2, min_calls=30)
        figures[key] = {**fast, "baseline_p50_us": slow["p50_us"], "ratio_vs_baseline": slow["p50_us"] / fast["p50_us"]}

    body = ldmrs_body()
    if body is not None:
        from drivers.sick.ldmrs.codec import decode_scan as ldmrs_decode
        from drivers.sick.ldmrs.reference import reference_decode_scan

        data, ld_source = body
        results["ldmrs_source"] = ld_source
        fast = time_calls(lambda: ldmrs_decode(data), seconds)
        slow = time_calls(lambda: reference_decode_scan(data), seconds / 2, min_calls=30)
        figures["ldmrs_740"] = {**fast, "baseline_p50_us": slow["p50_us"],
                                "ratio_vs_baseline": slow["p50_us"] / fast["p50_us"]}
        tilt = math.radians(1.2)  # an 8-layer device: elevations per point from the mirror tilt
        fast = time_calls(lambda: ldmrs_decode(data, beam_tilt_rad=tilt), seconds)
        slow = time_calls(lambda: reference_decode_scan(data, beam_tilt_rad=tilt), seconds / 2, min_calls=30)
        figures["ldmrs_740_tilt"] = {**fast, "baseline_p50_us": slow["p50_us"],
                                     "ratio_vs_baseline": slow["p50_us"] / fast["p50_us"]}

    print(f"{'decode':<14} {'p50 us':>9} {'p99 us':>9} {'budget':>8} {'baseline us':>12} {'ratio':>7}")
    for key, f in figures.items():
        print(f"{key:<14} {f['p50_us']:9.2f} {f['p99_us']:9.2f} {BUDGET_US[key]:8.1f} {f['baseline_p50_us']:12.1f} "
              f"{f['ratio_vs_baseline']:7.1f}")
        results[f"{key}_p50_us"] = round(f["p50_us"], 2)
        results[f"{key}_p99_us"] = round(f["p99_us"], 2)
        results[f"{key}_baseline_p50_us"] = round(f["baseline_p50_us"], 1)
        results[f"{key}_ratio_vs_baseline"] = round(f["ratio_vs_baseline"], 1)
        results[f"{key}_within_budget"] = f["p50_us"] <= BUDGET_US[key]

    streams = {"cola-a": [frame(colaa, "cola-a")] * 500, "cola-b": [frame(colab, "cola-b")] * 500}
    streams["cola-b-client"] = streams["cola-b"]
    if body is not None:
        from drivers.sick.ldmrs.codec import LdmrsFrame

        streams["ldmrs"] = [LdmrsFrame(0x2202, body[0]).encode()] * 200
    print(f"{'framer':<14} {'MB/s':>9} {'telegrams/s':>12}")
    for kind, telegrams in streams.items():
        t = framer_throughput(kind, telegrams, seconds)
        print(f"{kind:<14} {t['mb_s']:9.1f} {t['telegrams_s']:12.0f}")
        results[f"framer_{kind.replace('-', '_')}_mb_s"] = round(t["mb_s"], 1)
        results[f"framer_{kind.replace('-', '_')}_telegrams_s"] = round(t["telegrams_s"])
    results["ratio_vs_baseline"] = round(min(f["ratio_vs_baseline"] for f in figures.values()), 1)
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
