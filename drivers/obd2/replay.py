"""Offline decoding of a recorded bus: the daemon's decode path driven by the log's own timestamps.

`LogDecoder.feed(msg)` moves a `ManualClock` to the frame's recorded time, passes the frame to the same
`BroadcastListener` the live driver uses, decodes recorded OBD-II speed answers with the same codec, and keeps
per-id period statistics. `snapshot()` is the vehicle state at the current log time. A frame whose timestamp is
NaN, infinite or beyond `MAX_LOG_TIME_S` is counted in `bad_timestamps` and not used; one recorded before the
previous frame is counted in `time_went_back` and leaves the clock where it is.
`recorded_obd_speed(msg)` is that OBD-II decode alone (fast replay of a drive log uses it too).
"""

from __future__ import annotations

import math
import statistics
from collections import defaultdict
from dataclasses import dataclass

import can
from cantools.database.can import Database

from daemon.core.clock import NS_PER_S, ManualClock
from daemon.core.config.schema import Freshness, Vehicle
from drivers.obd2 import codec
from drivers.obd2.broadcast import BroadcastDecoder
from drivers.obd2.driver import BroadcastListener
from drivers.obd2.errors import ObdFrameError
from drivers.obd2.guard import RESPONSE_IDS
from drivers.obd2.pids import VEHICLE_SPEED
from drivers.obd2.state import VehicleState, VehicleStateTracker

MAX_LOG_TIME_S = 1e10
"""Largest |timestamp| of a logged frame, s (year 2286 as a Unix time; logs hold Unix or relative times)."""


@dataclass(frozen=True)
class PeriodSummary:
    count: int
    median_ms: float | None
    mean_ms: float | None
    min_ms: float | None
    max_ms: float | None

    def as_dict(self) -> dict[str, object]:
        def r(v: float | None) -> float | None:
            return None if v is None else round(v, 3)
        return {"count": self.count, "median_period_ms": r(self.median_ms), "mean_period_ms": r(self.mean_ms),
                "min_period_ms": r(self.min_ms), "max_period_ms": r(self.max_ms)}


class PeriodStats:
    """Intervals between successive frames of each id."""

    def __init__(self) -> None:
        self._last: dict[int, float] = {}
        self._intervals: dict[int, list[float]] = defaultdict(list)
        self._counts: dict[int, int] = defaultdict(int)

    def add(self, arbitration_id: int, t_s: float) -> None:
        last = self._last.get(arbitration_id)
        if last is not None:
            self._intervals[arbitration_id].append(t_s - last)
        self._last[arbitration_id] = t_s
        self._counts[arbitration_id] += 1

    def summary(self, arbitration_id: int) -> PeriodSummary:
        values = self._intervals.get(arbitration_id, [])
        ms = [v * 1000.0 for v in values]
        if not ms:
            return PeriodSummary(self._counts.get(arbitration_id, 0), None, None, None, None)
        return PeriodSummary(self._counts[arbitration_id], statistics.median(ms), statistics.fmean(ms), min(ms),
                             max(ms))

    def ids(self) -> list[int]:
        return sorted(self._counts)


class LogDecoder:
    def __init__(self, db: Database, vehicle: Vehicle | None = None, freshness: Freshness | None = None) -> None:
        self.db = db
        self.clock = ManualClock()
        self.decoder = BroadcastDecoder(db)
        self.tracker = VehicleStateTracker(vehicle or Vehicle(), freshness or Freshness())
        self.tracker.obd_status = "recorded"
        self.listener = BroadcastListener(self.decoder, self.tracker, self.clock)
        self.periods = PeriodStats()
        self.frames = 0
        self.first_s: float | None = None
        self.last_s: float | None = None
        self.time_went_back = 0
        self.bad_timestamps = 0
        """Frames left out because their timestamp is NaN, infinite or beyond MAX_LOG_TIME_S."""
        self.obd_errors = 0

    @property
    def log_time_s(self) -> float:
        return 0.0 if self.first_s is None or self.last_s is None else self.last_s - self.first_s

    def feed(self, msg: can.Message) -> None:
        t = msg.timestamp
        if not isinstance(t, (int, float)) or not math.isfinite(t) or abs(t) > MAX_LOG_TIME_S:
            self.bad_timestamps += 1  # NaN, infinite or absurd: the frame has no usable time, so it is not used
            return
        if self.first_s is None:
            self.first_s = t
        target_ns = round((t - self.first_s) * NS_PER_S)
        if target_ns < self.clock.monotonic_ns():
            self.time_went_back += 1  # out-of-order records: keep the clock where it is
        else:
            self.clock.set(target_ns)
            self.last_s = t
        self.frames += 1
        if msg.is_error_frame or msg.is_remote_frame:
            return
        self.periods.add(msg.arbitration_id, t)
        if msg.arbitration_id in RESPONSE_IDS and not msg.is_extended_id:
            self._recorded_obd(msg)
        else:
            self.listener.on_message_received(msg)

    def _recorded_obd(self, msg: can.Message) -> None:
        if not track_recorded_obd(msg, self.tracker, self.clock.monotonic_ns()):
            self.obd_errors += 1

    def snapshot(self) -> VehicleState:
        return self.tracker.snapshot(self.clock.monotonic_ns())


def track_recorded_obd(msg: can.Message, tracker: VehicleStateTracker, now_ns: int) -> bool:
    """Give `tracker` the speed of a recorded OBD-II answer frame, if it holds one; False when the frame does
    not decode (the caller counts it)."""
    try:
        speed = recorded_obd_speed(msg)
    except ObdFrameError:
        return False
    if speed is not None:
        tracker.on_obd_speed(speed, now_ns)
    return True


def recorded_obd_speed(msg: can.Message) -> float | None:
    """The vehicle speed (m/s) of a recorded OBD-II answer frame (single frames only), None for any other
    answer; ObdFrameError for one that does not decode. Speed answers a tester got during the recording
    count as OBD-II speed."""
    frame = codec.decode_frame(msg.arbitration_id, msg.data)
    if not isinstance(frame, codec.SingleFrame):
        return None
    response = codec.parse_payload(msg.arbitration_id, frame.payload)
    if isinstance(response, codec.PositiveResponse) and VEHICLE_SPEED.number in response.data:
        value = response.value(VEHICLE_SPEED.number)
        return float(value)  # type: ignore[arg-type]  # the speed PID decodes to a number
    return None
