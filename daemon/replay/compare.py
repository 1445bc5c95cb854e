"""Two runs' decisions and warnings, compared: what a process-replay regression test reports.

    tolerances = Tolerances(floats={"min_dist_to_obstacles_m": 0.01}, time_s=0.002)
    differences = compare_runs(reference, replayed, tolerances)   # [(key, publish ns, JSON payload)] each
    for d in differences: print(d.describe(log_start_ns))

Decisions are paired by what made them: a trigger scan's decision by its trigger sensor and that scan's
receive time (`trigger_recv_ns`, recorded exactly), a `timer` decision by its stamp within `time_s`. Paired
decisions are compared field by field: strings, booleans, integers and sensor sets exactly, floats within
their tolerance (`floats[field]`, else `default_float`), the ages of `ages_s` and `sensors_left_out` within
`time_s`. What is left unpaired on either side is a decision one run made and the other did not. The cycle
counter (`seq`), the stamps and the measured `compute_ms` are not compared: they say when and how fast, not
what was decided.

Warnings are compared as their changes (a warning raised, cleared or changing level), paired in order by code,
change and level within `time_s`; each paired change's warning is compared on its level and figures. Repeats
(a message with no change, every `assist.repeat_s`) follow from the changes and are not compared.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from daemon.core.clock import NS_PER_S

Output = tuple[str, int, bytes]
"""(key after the prefix, publish time ns, JSON payload)."""

IGNORED_DECISION_FIELDS = frozenset({"version", "stamp_ns", "wall_ns", "seq", "compute_ms", "trigger_recv_ns"})
AGE_FIELDS = frozenset({"ages_s", "sensors_left_out"})
COMPARED_KEYS = ("decision", "warnings")


@dataclass(frozen=True)
class Tolerances:
    """How far two runs may differ and still agree."""

    floats: Mapping[str, float] = field(default_factory=dict)
    """Absolute tolerance per field name (a decision's field, or a warning figure's name)."""
    default_float: float = 1e-9
    """Absolute tolerance of every other float."""
    time_s: float = 0.0
    """How far apart two timer decisions or two warning changes may be to pair, and two ages may differ, s."""

    def of(self, name: str) -> float:
        return self.floats.get(name, self.default_float)


@dataclass(frozen=True)
class Difference:
    key: str
    """`decision` or `warnings`."""
    at_ns: int
    """When it happened (the reference's stamp where it has one)."""
    text: str

    def describe(self, origin_ns: int = 0) -> str:
        return f"{(self.at_ns - origin_ns) / NS_PER_S:10.3f} s  {self.key}: {self.text}"


def outputs_of(records: Iterable[Any]) -> list[Output]:
    """A drive log's JSON records (`JsonRecord`) as outputs, keyed after their prefix (`atlascar2/decision`
    -> `decision`)."""
    return [(record.key.rsplit("/", 1)[-1], record.recv_ns, record.payload) for record in records]


def compare_runs(reference: Iterable[Output], replayed: Iterable[Output], tolerances: Tolerances) -> list[Difference]:
    """Every difference in decisions and warnings between two runs, in time order."""
    ref = _by_key(reference)
    new = _by_key(replayed)
    differences = _decisions(ref["decision"], new["decision"], tolerances)
    differences += _warnings(ref["warnings"], new["warnings"], tolerances)
    differences.sort(key=lambda d: d.at_ns)
    return differences


def _by_key(outputs: Iterable[Output]) -> dict[str, list[dict[str, Any]]]:
    found: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for key, _, payload in outputs:
        if key in COMPARED_KEYS:
            found[key].append(json.loads(payload))
    return found


# ---------------------------------------------------------------------------------------------- decisions
def _decisions(ref: list[dict[str, Any]], new: list[dict[str, Any]], tol: Tolerances) -> list[Difference]:
    out: list[Difference] = []
    by_scan = {(d["trigger"], d["trigger_recv_ns"]): d for d in new if d.get("trigger_recv_ns") is not None}
    new_timers = [d for d in new if d.get("trigger_recv_ns") is None]
    used_timers: set[int] = set()
    paired_scans: set[tuple[str, int]] = set()
    window_ns = round(tol.time_s * NS_PER_S)
    for old in ref:
        scan = old.get("trigger_recv_ns")
        if scan is not None:
            match = by_scan.get((old["trigger"], scan))
            if match is not None:
                paired_scans.add((old["trigger"], scan))
        else:
            match = _nearest(old["stamp_ns"], new_timers, used_timers, window_ns)
        if match is None:
            out.append(Difference("decision", old["stamp_ns"], f"{_name(old)} only in the reference"))
            continue
        out += [Difference("decision", old["stamp_ns"], f"{_name(old)} {text}") for text in _fields(old, match, tol)]
    for index, d in enumerate(new_timers):
        if index not in used_timers:
            out.append(Difference("decision", d["stamp_ns"], f"{_name(d)} only in the replay"))
    for key, d in by_scan.items():
        if key not in paired_scans:
            out.append(Difference("decision", d["stamp_ns"], f"{_name(d)} only in the replay"))
    return out


def _name(d: dict[str, Any]) -> str:
    if d.get("trigger_recv_ns") is not None:
        return f"of the {d['trigger']} scan received at {d['trigger_recv_ns']} ns"
    return f"timer decision at {d['stamp_ns']} ns"


def _nearest(stamp: int, candidates: list[dict[str, Any]], used: set[int], window_ns: int) -> dict[str, Any] | None:
    best: int | None = None
    for index, d in enumerate(candidates):
        if index in used:
            continue
        gap = abs(d["stamp_ns"] - stamp)
        if gap <= window_ns and (best is None or gap < abs(candidates[best]["stamp_ns"] - stamp)):
            best = index
        elif d["stamp_ns"] > stamp + window_ns:
            break
    if best is None:
        return None
    used.add(best)
    return candidates[best]


def _fields(old: dict[str, Any], new: dict[str, Any], tol: Tolerances) -> list[str]:
    texts: list[str] = []
    for name in sorted(set(old) | set(new)):
        if name in IGNORED_DECISION_FIELDS:
            continue
        a, b = old.get(name), new.get(name)
        if name in AGE_FIELDS:
            texts += _ages(name, a or {}, b or {}, tol.time_s)
        elif name == "sensors_used":
            if sorted(a or []) != sorted(b or []):
                texts.append(f"sensors_used {a} != {b}")
        elif not _same(a, b, tol.of(name)):
            texts.append(f"{name} {a!r} != {b!r}")
    return texts


def _ages(name: str, a: dict[str, Any], b: dict[str, Any], time_s: float) -> list[str]:
    if set(a) != set(b):
        return [f"{name} sensors {sorted(a)} != {sorted(b)}"]
    return [f"{name}[{sensor}] {a[sensor]!r} != {b[sensor]!r}" for sensor in sorted(a)
            if not _same(a[sensor], b[sensor], time_s)]


def _same(a: Any, b: Any, tolerance: float) -> bool:
    if isinstance(a, bool) or isinstance(b, bool) or a is None or b is None:
        return a == b and type(a) is type(b)
    if isinstance(a, float | int) and isinstance(b, float | int):
        if isinstance(a, int) and isinstance(b, int):
            return a == b
        return math.isclose(a, b, rel_tol=0.0, abs_tol=tolerance)
    return bool(a == b)


# ----------------------------------------------------------------------------------------------- warnings
def _changes(messages: list[dict[str, Any]]) -> list[tuple[int, str, str, str | None, dict[str, Any] | None]]:
    """(stamp, code, change, level, the warning as it stood then, None once cleared) of every change."""
    found = []
    for message in messages:
        active = {w["code"]: w for w in message.get("active", [])}
        for change in message.get("changes", []):
            found.append((message["stamp_ns"], change["code"], change["change"], change["level"],
                          active.get(change["code"])))
    return found


def _warnings(ref: list[dict[str, Any]], new: list[dict[str, Any]], tol: Tolerances) -> list[Difference]:
    out: list[Difference] = []
    window_ns = round(tol.time_s * NS_PER_S)
    pending = _changes(new)
    used: set[int] = set()
    for stamp, code, change, level, warning in _changes(ref):
        match = None
        for index, candidate in enumerate(pending):
            if index in used or candidate[1:4] != (code, change, level):
                continue
            if abs(candidate[0] - stamp) <= window_ns:
                match = index
                break
            if candidate[0] > stamp + window_ns:
                break
        what = f"{code} {change}" + (f" ({level})" if level else "")
        if match is None:
            out.append(Difference("warnings", stamp, f"{what} only in the reference"))
            continue
        used.add(match)
        other = pending[match][4]
        if warning is not None and other is not None:
            figures_a, figures_b = warning.get("figures", {}), other.get("figures", {})
            for name in sorted(set(figures_a) | set(figures_b)):
                if not _same(figures_a.get(name), figures_b.get(name), tol.of(name)):
                    out.append(Difference("warnings", stamp, f"{what}: figure {name} {figures_a.get(name)!r} != "
                                                             f"{figures_b.get(name)!r}"))
    for index, (stamp, code, change, level, _) in enumerate(pending):
        if index not in used:
            out.append(Difference("warnings", stamp, f"{code} {change}" + (f" ({level})" if level else "")
                                  + " only in the replay"))
    return out
