"""Health per component: lidars, CAN, the planner; what `atlascar2/health` publishes and the status tells.

Fed with plain facts as they happen (a scan's receive time, a link state, counters read from the drivers,
every cycle's result) and asked for a `Health` message at any instant: no clock of its own, no I/O.
Rates are counts over the last second (the newest `RATE_WINDOW` stamps per input: bounded memory however
fast an input floods).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from daemon.core.clock import NS_PER_S
from daemon.runtime.messages import Component, Health

if TYPE_CHECKING:
    from daemon.runtime.records import CycleResult
    from drivers.obd2.state import VehicleState

RATE_WINDOW = 256


def _rate(stamps: deque[int], now_ns: int) -> float:
    cutoff = now_ns - NS_PER_S
    return float(sum(1 for t in stamps if t > cutoff))


@dataclass
class _Input:
    kind: str
    state: str = "starting"
    reason: str = ""
    stamps: deque[int] = field(default_factory=lambda: deque(maxlen=RATE_WINDOW))
    drops: int = 0
    reconnects: int = 0
    device: dict[str, str] = field(default_factory=dict)

    def component(self, now_ns: int) -> Component:
        age = (now_ns - self.stamps[-1]) / NS_PER_S if self.stamps else None
        return Component(kind=self.kind, state=self.state, reason=self.reason,  # type: ignore[arg-type]
                         rate_hz=_rate(self.stamps, now_ns), age_s=None if age is None else round(age, 4),
                         drops=self.drops, reconnects=self.reconnects, device=dict(self.device))


class HealthBoard:
    """Every component's latest facts; `snapshot(now_ns, wall_ns)` -> `Health`."""

    def __init__(self, sensors: tuple[str, ...], can_label: str) -> None:
        self._inputs = {name: _Input("lidar") for name in sensors}
        self._can = _Input("can", device={"bus": can_label})
        self._planner = _Input("planner")
        self._recorder: _Input | None = None
        self.changed = True
        """Set when a state changed since the last snapshot (the publisher sends health at once then)."""

    # -- lidars
    def scan(self, sensor: str, recv_ns: int) -> None:
        self._inputs[sensor].stamps.append(recv_ns)

    def link_state(self, sensor: str, state: str, reason: str) -> None:
        entry = self._inputs[sensor]
        if entry.state != state:
            self.changed = True
        entry.state, entry.reason = state, reason

    def counters(self, sensor: str, *, drops: int, reconnects: int, device: dict[str, str] | None = None) -> None:
        entry = self._inputs[sensor]
        entry.drops, entry.reconnects = drops, reconnects
        if device:
            entry.device = device

    # -- CAN
    def vehicle(self, state: VehicleState, *, bad_frames: int, frames_total: int | None = None,
                error: str | None = None) -> None:
        can = self._can
        speed = state.speed
        new = "ok" if speed.value is not None else ("error" if error else "stale")
        if new != can.state:
            self.changed = True
        can.state = new
        can.reason = (f"speed from {speed.source.value}" if speed.value is not None and speed.source
                      else (error or speed.reason or ""))
        can.drops = bad_frames
        if speed.recv_ns is not None and (not can.stamps or can.stamps[-1] != speed.recv_ns):
            can.stamps.append(speed.recv_ns)

    # -- planner
    def cycle(self, result: CycleResult, done_ns: int) -> None:
        planner = self._planner
        new = "degraded" if result.degraded else "full" if result.decided else "no_decision"
        if new != planner.state:
            self.changed = True
        planner.state = new
        planner.reason = ("; ".join(h.reason for h in result.holds) if result.holds else
                          f"without {', '.join(result.left_out)}" if result.left_out else "every sensor fresh")
        planner.stamps.append(done_ns)

    def cycle_failed(self, reason: str, now_ns: int) -> None:
        if self._planner.state != "error":
            self.changed = True
        self._planner.state, self._planner.reason = "error", reason
        self._planner.drops += 1

    # -- recording (`atlascar2 run --record`)
    def recorder(self, state: str, reason: str, *, drops: int, device: dict[str, str]) -> None:
        """The recorder's state (`recording`, `stopped`, `failed`): a failed recording is this component's
        error, not the daemon's (the overall state stays the planner's)."""
        entry = self._recorder
        if entry is None:
            entry = self._recorder = _Input("recorder")
        if entry.state != state:
            self.changed = True
        entry.state, entry.reason, entry.drops, entry.device = state, reason, drops, dict(device)

    @property
    def planner_state(self) -> str:
        return self._planner.state

    def snapshot(self, now_ns: int, wall_ns: int) -> Health:
        self.changed = False
        components = {name: entry.component(now_ns) for name, entry in self._inputs.items()}
        components["can"] = self._can.component(now_ns)
        components["planner"] = self._planner.component(now_ns)
        if self._recorder is not None:
            components["recorder"] = self._recorder.component(now_ns)
        state = {"full": "ok", "degraded": "degraded", "no_decision": "no_decision",
                 "error": "no_decision"}.get(self._planner.state, "starting")
        return Health(stamp_ns=now_ns, wall_ns=wall_ns, state=state,  # type: ignore[arg-type]
                      components=components)
