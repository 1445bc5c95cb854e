"""The daemon's logic without its I/O: inputs in, messages out, on the times it is given.

    nav = Navigator(config)
    if nav.offer(received_scan):                     # a driver's delivery; True: the trigger sensor's scan
        outputs = nav.step(now_ns, wall_ns, can.state(), trigger="lms_left")
    outputs += nav.tick(now_ns, wall_ns)             # between cycles: periodic warning repeats
    for key, message in outputs: publish(key, message)

Each sensor's newest scan waits in a latest-wins `Mailbox` (overwritten scans are counted as drops, never
queued). `step` runs one `PlanningCycle` on the newest scan of every sensor, folds the result into the
warning board and the health board, and returns what to publish: the decision and `min_dist_to_obstacles`
when there is one, and the warnings when they changed or are due. The service (`daemon.service`) feeds it
from the real drivers on the system clock; replay can feed it recorded inputs on a `ManualClock`.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from daemon.core.clock import NS_PER_S
from daemon.core.config.schema import AppConfig
from daemon.runtime.health import HealthBoard
from daemon.runtime.mailbox import Mailbox
from daemon.runtime.messages import (
    Decision,
    Message,
    MinDist,
    Status,
    VehicleReading,
    VehicleReport,
)
from daemon.runtime.records import CycleResult
from drivers.obd2.state import Reading, VehicleState
from drivers.sick.link import ReceivedScan, SensorLink

if TYPE_CHECKING:
    from daemon.core.config.schema import Assist
    from daemon.runtime.assist import Condition, WarningBoard
    from daemon.runtime.cycle import PlanningCycle
    from planner.scans import Scan

Outputs = list[tuple[str, Message]]
COMPUTE_WINDOW = 1000


def _ms(ns: int) -> float:
    return round(ns / 1e6, 4)


class Navigator:
    def __init__(self, config: AppConfig, planning: PlanningCycle | None = None) -> None:
        self.config = config
        self.sensors = config.enabled_sensors
        self.trigger = config.trigger_sensor
        # Without a lidar there is nothing to plan (vehicle state and health only): the planner's modules, and
        # numba with them, are not even imported (the daemon's SocketCAN test runs so in an emulated VM).
        self.planning: PlanningCycle | None = planning
        self.warnings: WarningBoard | None = None
        self._from_received: Callable[[ReceivedScan[object]], Scan | None] | None = None
        self._assess: Callable[[CycleResult, Assist], list[Condition]] | None = None
        if self.sensors:
            from daemon.runtime.assist import WarningBoard, assess
            from daemon.runtime.cycle import PlanningCycle
            from daemon.runtime.scans import from_received

            self.planning = planning or PlanningCycle(config)
            self.warnings = WarningBoard(config.assist)
            # kept here: an import statement in `offer` and `warn` costs a microsecond at every scan and cycle
            self._from_received, self._assess = from_received, assess
        self.mailboxes: dict[str, Mailbox[Scan]] = {name: Mailbox() for name in self.sensors}
        self._recv_ns: dict[str, int] = {}
        self._lms_headers: dict[str, Any] = {}
        self.health = HealthBoard(self.sensors, f"{config.can.interface}:{config.can.channel}")
        self.latest: CycleResult | None = None
        self.cycles = self.decisions = self.degraded = self.holds = self.errors = 0
        self.compute_ns: deque[int] = deque(maxlen=COMPUTE_WINDOW)

    # -------------------------------------------------------------------------------------------- inputs
    def offer(self, received: ReceivedScan[object]) -> bool:
        """Keep a driver's scan as its sensor's newest; True when it is the trigger sensor's."""
        box = self.mailboxes.get(received.sensor)
        if box is None or self._from_received is None:
            return False
        scan = self._from_received(received)
        if scan is None:
            return False
        box.put(scan)
        telegram = getattr(received.scan, "telegram", None)  # an LMS1xx scan: its header names the device
        if telegram is not None:
            self._lms_headers[received.sensor] = telegram.header
        self._recv_ns[received.sensor] = received.recv_ns
        self.health.scan(received.sensor, received.recv_ns)
        return received.sensor == self.trigger

    # -------------------------------------------------------------------------------------------- cycles
    def step(self, now_ns: int, wall_ns: int, vehicle: VehicleState, trigger: str = "timer") -> Outputs:
        """One cycle: what to publish, the decision first (`cycle`, then `decide`, then `warn`)."""
        result = self.cycle(now_ns, vehicle, trigger)
        return self.decide(result, wall_ns) + self.warn(result, wall_ns)

    def cycle(self, now_ns: int, vehicle: VehicleState, trigger: str = "timer") -> CycleResult:
        """Plan on the newest scan of every sensor."""
        if self.planning is None:
            raise RuntimeError("no lidar is enabled: nothing to plan")
        scans = [scan for box in self.mailboxes.values() if (scan := box.take()) is not None]
        return self.planning.run(scans, vehicle, now_ns, trigger)

    def decide(self, result: CycleResult, wall_ns: int) -> Outputs:
        """Count a cycle and give its decision (nothing on a hold): the part worth publishing at once."""
        self.latest = result
        self.cycles += 1
        self.compute_ns.append(result.compute_ns)
        self.health.cycle(result, result.now_ns + result.compute_ns)
        if not result.decided:
            self.holds += 1
            return []
        self.decisions += 1
        self.degraded += result.degraded
        return [("decision", self.decision(result, wall_ns))]

    def warn(self, result: CycleResult, wall_ns: int) -> Outputs:
        """The cycle's driver-assist conditions into the warning board; the warnings if they are due."""
        assert self.warnings is not None and self._assess is not None  # a cycle ran: there is a lidar
        warnings = self.warnings.update(self._assess(result, self.config.assist), result.now_ns, wall_ns)
        return [] if warnings is None else [("warnings", warnings)]

    def min_dist(self, wall_ns: int) -> Outputs:
        """The newest decision's `min_dist_to_obstacles` (the dashboard rate publishes it on its own key)."""
        result = self.latest
        if result is None or result.plan is None:
            return []
        return [("min_dist_to_obstacles", MinDist(stamp_ns=result.now_ns, wall_ns=wall_ns, seq=result.seq,
                                                  min_dist_to_obstacles_m=round(
                                                      result.plan.min_dist_to_obstacles_m, 3)))]

    def link_counters(self, name: str, link: SensorLink[Any]) -> None:
        """A lidar link's counters and its device's identity into health: drops (overwritten scans and bad
        telegrams), reconnects, the LMS serial from its scans' headers, the LD-MRS status from its start-up."""
        device: dict[str, str] = {}
        header = self._lms_headers.get(name)
        if header is not None:
            device = {"model": "LMS1xx", "serial": f"{header.serial_number:X}",
                      "device_number": str(header.device_number)}
        status = getattr(link, "device_status", None)
        if status is not None:
            device = {"model": "LD-MRS", "serial": f"{status.serial_year_week:04X}-{status.serial_counter}",
                      "firmware": f"0x{status.firmware_version:04X}", "fpga": f"0x{status.fpga_version:04X}"}
        drops = self.mailboxes[name].overwritten + getattr(link, "decode_errors", 0)
        self.health.counters(name, drops=drops, reconnects=max(0, link.connects - 1), device=device)

    def cycle_failed(self, exc: BaseException, now_ns: int) -> None:
        """A cycle raised (a bug or input nothing else caught): counted and reported, the daemon goes on."""
        self.errors += 1
        self.health.cycle_failed(f"cycle raised {type(exc).__name__}: {exc}", now_ns)

    def tick(self, now_ns: int, wall_ns: int) -> Outputs:
        if self.warnings is None:
            return []
        due = self.warnings.due(now_ns, wall_ns)
        return [] if due is None else [("warnings", due)]

    # ------------------------------------------------------------------------------------------ messages
    def decision(self, result: CycleResult, wall_ns: int) -> Decision:
        plan = result.plan
        assert plan is not None
        steering = plan.advised_road_wheel_angle
        road = result.vehicle.road_wheel_angle.value
        report = result.cloud.report
        return Decision(
            stamp_ns=result.now_ns, wall_ns=wall_ns, seq=result.seq,
            status="degraded" if result.left_out else "full", sensors_used=list(result.used),
            sensors_left_out={n: None if a is None else round(a, 4) for n, a in result.left_out.items()},
            steering_road_wheel_deg=None if steering is None else round(math.degrees(steering), 3),
            advised_speed_mps=round(plan.advised_speed_mps, 3), free_path=plan.free, chosen_index=plan.chosen_index,
            min_dist_to_obstacles_m=round(plan.min_dist_to_obstacles_m, 3),
            vehicle_speed_mps=round(result.vehicle.speed.value or 0.0, 3),
            road_wheel_deg=None if road is None else round(math.degrees(road), 3), trigger=result.trigger,
            trigger_recv_ns=self._recv_ns.get(result.trigger),
            ages_s={n: None if a is None else round(a, 4) for n, a in zip(report.sensor_names, report.ages_s)},
            compute_ms=_ms(result.compute_ns))

    @staticmethod
    def vehicle_report(state: VehicleState, wall_ns: int) -> VehicleReport:
        def reading(r: Reading[Any], scale: float | None = None) -> VehicleReading:
            value: object = r.value
            if value is not None and scale is not None:
                value = round(float(value) * scale, 3)  # type: ignore[arg-type]  # numeric readings only
            elif value is not None:
                value = getattr(value, "value", value)
            return VehicleReading(value=value, source=r.source.value if r.source else None,  # type: ignore[arg-type]
                                  age_s=None if r.age_s is None else round(r.age_s, 4), reason=r.reason)

        return VehicleReport(stamp_ns=state.time_ns, wall_ns=wall_ns, speed_mps=reading(state.speed, 1.0),
                             steering_wheel_deg=reading(state.steering_wheel_angle, 180.0 / math.pi),
                             road_wheel_deg=reading(state.road_wheel_angle, 180.0 / math.pi),
                             gear=reading(state.gear))

    def status(self, now_ns: int, wall_ns: int, *, ready: bool, uptime_s: float, keys: list[str]) -> Status:
        compute = np.asarray(self.compute_ns, dtype=float) / 1e6
        last = self.latest
        age = None if last is None else (now_ns - last.now_ns) / NS_PER_S
        return Status(stamp_ns=now_ns, wall_ns=wall_ns, state=self.health.planner_state, uptime_s=round(uptime_s, 3),
                      ready=ready, trigger=self.trigger, cycles=self.cycles, decisions=self.decisions,
                      degraded_decisions=self.degraded, holds=self.holds, cycle_errors=self.errors,
                      compute_ms_p50=None if not compute.size else round(float(np.percentile(compute, 50)), 4),
                      compute_ms_p99=None if not compute.size else round(float(np.percentile(compute, 99)), 4),
                      overwritten={n: b.overwritten for n, b in self.mailboxes.items()},
                      last_cycle_age_s=None if age is None else round(age, 4), keys=keys)
