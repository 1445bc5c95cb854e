"""Two runs' decisions and warnings, compared: what a process-replay regression test reports.

    comparison = compare_runs(reference, replayed, Tolerances())  # [(key, publish ns, JSON payload)] each
    for d in comparison.differences: print(d.describe(log_start_ns))
    compare_runs(live_recording, replayed, ROUND_TRIP)             # a live run against its replay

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
from collections import defaultdict, deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from daemon.core.clock import NS_PER_S

Output = tuple[str, int, bytes]
"""(key after the prefix, publish time ns, JSON payload)."""

IGNORED_DECISION_FIELDS = frozenset({"version", "stamp_ns", "wall_ns", "seq", "compute_ms", "trigger_recv_ns"})
AGE_FIELDS = frozenset({"ages_s", "sensors_left_out"})
COMPARED_KEYS = ("decision", "warnings")
AGE_ROUNDING_S = 1e-4
LATE_MS = 1.0
"""A decision planned this long after its trigger scan says so in its difference (a loaded live machine)."""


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


ROUND_TRIP = Tolerances(floats={"min_dist_to_obstacles_m": 0.005}, time_s=0.01)
"""A live run against its fast replay (docs/replay.md): the live cycle plans when its loop gets to the trigger
scan, the replay at the scan's receive time; the clearance (motion-compensated to the planning time) moves by
up to a few mm in that, and timer cycles and warning changes shift by the loop's latency."""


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


@dataclass
class Comparison:
    differences: list[Difference]
    """Every difference, in time order: empty when the runs agree."""
    pairs: list[tuple[dict[str, Any], dict[str, Any], list[str]]]
    """(reference decision, replayed decision, how they differ) of every paired decision."""
    reference_decisions: int = 0
    replayed_decisions: int = 0

    @property
    def agreeing(self) -> int:
        """Paired decisions with no difference."""
        return sum(1 for _, _, texts in self.pairs if not texts)


def compare_runs(reference: Iterable[Output], replayed: Iterable[Output], tolerances: Tolerances) -> Comparison:
    """Every difference in decisions and warnings between two runs, in time order, and the paired decisions."""
    ref = _by_key(reference)
    new = _by_key(replayed)
    differences, pairs = _decisions(ref["decision"], new["decision"], tolerances)
    differences += _warnings(ref["warnings"], new["warnings"], tolerances)
    differences.sort(key=lambda d: d.at_ns)
    return Comparison(differences, pairs, len(ref["decision"]), len(new["decision"]))


def _by_key(outputs: Iterable[Output]) -> dict[str, list[dict[str, Any]]]:
    found: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for key, _, payload in outputs:
        if key in COMPARED_KEYS:
            found[key].append(json.loads(payload))
    return found


# ---------------------------------------------------------------------------------------------- decisions
def _decisions(ref: list[dict[str, Any]], new: list[dict[str, Any]],
               tol: Tolerances) -> tuple[list[Difference], list[tuple[dict[str, Any], dict[str, Any], list[str]]]]:
    out: list[Difference] = []
    pairs: list[tuple[dict[str, Any], dict[str, Any], list[str]]] = []
    by_scan: dict[tuple[str, int], deque[dict[str, Any]]] = defaultdict(deque)
    for d in new:
        if d.get("trigger_recv_ns") is not None:
            by_scan[(d["trigger"], d["trigger_recv_ns"])].append(d)  # a coalesced trigger may decide twice
    new_timers = [d for d in new if d.get("trigger_recv_ns") is None]
    used_timers: set[int] = set()
    window_ns = round(tol.time_s * NS_PER_S)
    for old in ref:
        scan = old.get("trigger_recv_ns")
        if scan is not None:
            waiting = by_scan.get((old["trigger"], scan))
            match = waiting.popleft() if waiting else None
        else:
            match = _nearest(old["stamp_ns"], new_timers, used_timers, window_ns)
        if match is None:
            out.append(Difference("decision", old["stamp_ns"], f"{_name(old)} only in the reference"))
            continue
        texts = _fields(old, match, tol)
        pairs.append((old, match, texts))
        if texts:
            out.append(Difference("decision", old["stamp_ns"], f"{_name(old)}: {'; '.join(texts)}"))
    for index, d in enumerate(new_timers):
        if index not in used_timers:
            out.append(Difference("decision", d["stamp_ns"], f"{_name(d)} only in the replay"))
    for waiting in by_scan.values():
        out += [Difference("decision", d["stamp_ns"], f"{_name(d)} only in the replay") for d in waiting]
    return out, pairs


def _name(d: dict[str, Any]) -> str:
    scan = d.get("trigger_recv_ns")
    if scan is None:
        return f"timer decision at {d['stamp_ns']} ns"
    late = (d["stamp_ns"] - scan) / 1e6
    return f"of the {d['trigger']} scan received at {scan} ns" + (f" (planned {late:.1f} ms after it)"
                                                                  if late >= LATE_MS else "")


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
            texts += _ages(name, _sweeps(old, a), _sweeps(new, b), tol.time_s)
        elif name == "sensors_used":
            if sorted(a or []) != sorted(b or []):
                texts.append(f"sensors_used {a} != {b}")
        elif not _same(a, b, tol.of(name)):
            texts.append(f"{name} {a!r} != {b!r}")
    return texts


def _sweeps(decision: dict[str, Any], ages: dict[str, float | None] | None) -> dict[str, float | None]:
    """Ages (planning time minus a sweep) as the sweeps' own times, s: what the inputs were, whenever the
    cycle ran (a live cycle runs when the loop gets to it, a replayed one at its trigger's receive time)."""
    at = decision["stamp_ns"] / NS_PER_S
    return {sensor: None if age is None else at - age for sensor, age in (ages or {}).items()}


def _ages(name: str, a: dict[str, Any], b: dict[str, Any], time_s: float) -> list[str]:
    if set(a) != set(b):
        return [f"{name} sensors {sorted(a)} != {sorted(b)}"]
    # ages are rounded to 0.1 ms in the messages
    return [f"{name}[{sensor}]: sweeps {a[sensor] - b[sensor]:+.4f} s apart" if a[sensor] is not None
            and b[sensor] is not None else f"{name}[{sensor}] {a[sensor]!r} != {b[sensor]!r}"
            for sensor in sorted(a) if not _same(a[sensor], b[sensor], time_s + AGE_ROUNDING_S)]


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
