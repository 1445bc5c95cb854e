"""Fast deterministic replay: a drive log's inputs through the daemon's own runtime on recorded time.

    replay = FastReplay(log, config, start_s=None, end_s=None)
    result = replay.run(writer)                  # writer: a DriveLogWriter for the outputs, or None
    result.outputs                               # [(key, recv_ns, payload)] of the recorded keys, in order
    replay_to_file(log, config, "out.mcap")      # the same, written with the configuration and what was run

Nothing opens a socket or reads a clock: one `ManualClock` moves from event to event. The events are the
log's messages in receive-time order (each lidar read, each CAN frame) and the deadlines of the daemon's own
tasks and of the links' start-up exchanges, merged in time order; at each one the clock is set to its time
and the same code the daemon runs handles it:

- lidar reads go to the sensor's own client (`client_for`, the codec and start-up of the live link; see
  `daemon.replay.links`), whose deliveries go to `Navigator.offer`;
- CAN frames pass the filters the live driver sets in the kernel and go to the driver's `BroadcastListener`
  (OBD-II speed answers to the OBD-II decode), stamped with their recorded receive times;
- cycles follow the service's rules (`daemon.runtime.schedule`): a trigger scan's delivery runs its cycle at
  its receive time, triggers closer than `MIN_INLINE_GAP_NS` coalesce into the cycle task, and the cycle
  task's fallback `timer` cycles and warning repeats fall due at `daemon.fallback_cycle_s`;
- health (`daemon.health_hz`, and on every change, checked every 0.1 s as the service does), and the
  vehicle state with `min_dist_to_obstacles` at `daemon.dashboard_hz`. The dashboard's hypotheses,
  obstacles and free space are built only with `dashboard=True` (a shapely union each: they are slow).
- the daemon's tasks (cycles, health, dashboard) start where the recorded daemon's did, at its first
  published health message; in a log without one (`atlascar2 record`, an import), at the window's start.

What is published is what the daemon publishes, JSON-encoded the same way, under the same keys. Two runs
over the same log with the same configuration give the same bytes: the cycle's measured compute time is
reported as 0 (`PlanningCycle(timer=...)`), and the output writer's chunks close on log time only.
"""

from __future__ import annotations

import functools
import heapq
import itertools
import json
import logging
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from daemon.core.clock import NS_PER_S, ManualClock, seconds_to_ns
from daemon.core.config import AppConfig
from daemon.recording.format import CanFrame, JsonRecord, LidarChunk, can_topic, lidar_topic
from daemon.recording.reader import DriveLog
from daemon.replay.links import RecordedLink, startup_recorded
from daemon.replay.timeline import Window
from daemon.runtime.messages import Message, encode
from daemon.runtime.navigator import Navigator, Outputs
from daemon.runtime.schedule import CycleTimer
from drivers.obd2.guard import RESPONSE_IDS
from drivers.obd2.replay import track_recorded_obd
from drivers.obd2.state import VehicleState, VehicleStateTracker
from drivers.sick.drain import pending_frames
from drivers.sick.ldmrs.framing import DATA_TYPE_REPLY, LdmrsFramer
from drivers.sick.link import ReceivedScan, StateChange

log = logging.getLogger(__name__)

HEALTH_POLL_NS = 100_000_000
"""The service's health task looks every 0.1 s (and publishes at `health_hz` or on a change)."""
STARTUP_HEAD_BYTES = 65536
"""A connection whose first 64 KiB show no reply is streamed without a start-up."""


@dataclass
class FastResult:
    outputs: list[tuple[str, int, bytes]] = field(default_factory=list)
    """(key after the prefix, publish time ns, JSON payload) of every published message, in order."""
    cycles: int = 0
    decisions: int = 0
    degraded: int = 0
    holds: int = 0
    cycle_errors: int = 0
    scans: dict[str, int] = field(default_factory=dict)
    can_frames: int = 0
    startups: dict[str, int] = field(default_factory=dict)
    """Start-up exchanges run again from the recorded replies, per sensor."""
    failed_startups: dict[str, list[str]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    log_seconds: float = 0.0

    def records(self, key: str) -> list[JsonRecord]:
        return [JsonRecord(k, t, p) for k, t, p in self.outputs if k == key]

    def summary(self) -> str:
        return (f"{self.log_seconds:.3f} s of log: {self.cycles} cycles, {self.decisions} decisions "
                f"({self.degraded} degraded), {self.holds} without a decision, {self.cycle_errors} failed; "
                + ", ".join(f"{n} {c} scans" for n, c in self.scans.items())
                + f"; {self.can_frames} CAN frames")


def _ldmrs_reply_in(head: bytes) -> bool:
    """Whether an LD-MRS connection's first bytes hold a command reply: its start-up was recorded. An LD-MRS
    streams to a client from the moment it connects, so replies may follow scans (a device that was hung
    sends what it had queued first); a recording without the start-up (a bag, a capture) holds none."""
    framer = LdmrsFramer()
    framer.feed(head)
    frames, _ = pending_frames(framer)
    return any(frame.data_type == DATA_TYPE_REPLY for frame in frames)


class _Timers:
    """Deadlines on the replay's clock, called in time order (ties in the order they were set)."""

    def __init__(self, clock: ManualClock) -> None:
        self.clock = clock
        self.heap: list[tuple[int, int, Callable[[], None]]] = []
        self._order = itertools.count()

    def at(self, at_ns: int, callback: Callable[[], None]) -> None:
        heapq.heappush(self.heap, (at_ns, next(self._order), callback))

    def run_until(self, limit_ns: int) -> None:
        heap, clock = self.heap, self.clock
        while heap and heap[0][0] <= limit_ns:
            at_ns, _, callback = heapq.heappop(heap)
            if at_ns > clock.monotonic_ns():
                clock.set(at_ns)
            callback()


class _RecordedVehicle:
    """The CAN driver's receive path on recorded frames: its kernel filters, its listener, its OBD-II decode."""

    def __init__(self, config: AppConfig, clock: ManualClock) -> None:
        from drivers.obd2.broadcast import BroadcastDecoder
        from drivers.obd2.bus import receive_filters
        from drivers.obd2.dbc import load_dbc
        from drivers.obd2.driver import BroadcastListener

        self.clock = clock
        self.tracker = VehicleStateTracker(config.vehicle, config.freshness)
        self.decoder = BroadcastDecoder(load_dbc(config.can.dbc))
        self.listener = BroadcastListener(self.decoder, self.tracker, clock)
        self.obd = config.can.obd.enabled and not config.can.listen_only
        self.tracker.obd_status = "recorded" if self.obd else "disabled"
        filters = receive_filters(self.decoder.frame_ids, obd=self.obd)
        self._filters = [(f["can_id"], f["can_mask"]) for f in filters]
        self._passes: dict[int, bool] = {}
        self.frames = 0
        self.obd_errors = 0

    def passes(self, msg: Any) -> bool:
        """What the kernel filters of the live driver let through (standard ids only)."""
        if msg.is_extended_id:
            return False
        arbitration_id = msg.arbitration_id
        verdict = self._passes.get(arbitration_id)
        if verdict is None:
            verdict = self._passes[arbitration_id] = any(arbitration_id & mask == can_id & mask
                                                         for can_id, mask in self._filters)
        return verdict

    def receive(self, msg: Any) -> None:
        if not self.passes(msg):
            return
        self.frames += 1
        self.listener.on_message_received(msg)
        answer = self.obd and msg.arbitration_id in RESPONSE_IDS and not (msg.is_error_frame or msg.is_remote_frame)
        if answer and not track_recorded_obd(msg, self.tracker, self.clock.monotonic_ns()):
            self.obd_errors += 1

    def state(self) -> VehicleState:
        return self.tracker.snapshot(self.clock.monotonic_ns())


class FastReplay:
    """One fast replay of one log window with one configuration (see the module docstring)."""

    def __init__(self, log: DriveLog, config: AppConfig, *, start_s: float | None = None,
                 end_s: float | None = None, dashboard: bool = False, keys: tuple[str, ...] | None = None) -> None:
        self.log = log
        self.config = config
        self.window = Window.of(log, start_s, end_s)
        self.dashboard = dashboard
        self.keys = frozenset(keys if keys is not None else config.recording.outputs)
        """The published keys kept in the result and written (default: those `run --record` records)."""
        self.prefix = config.zenoh.key_prefix
        self.clock = ManualClock(self.window.start_ns, self._wall_at(self.window.start_ns))
        self.timers = _Timers(self.clock)
        self.result = FastResult()
        self._writer: Any = None

    # ----------------------------------------------------------------------------------------- set-up
    def _wall_at(self, log_ns: int) -> int:
        """Wall time of a log instant: the daemon's own mapping where it published any, else the log's."""
        recording = self.log.recording
        if recording.get("clock") == "wall":
            return log_ns
        json_topics = [info.topic for info in self.log.channels().values() if info.kind == "json"]
        if json_topics:
            for record in self.log.messages(topics=json_topics):
                try:
                    value = json.loads(record.payload)  # type: ignore[union-attr]  # JSON topics only
                    return log_ns + int(value["wall_ns"]) - int(value["stamp_ns"])
                except (ValueError, KeyError, TypeError):
                    continue
        start_wall = recording.get("start_wall_ns", "")
        if start_wall.isdigit() and self.log.start_ns is not None:
            return log_ns + int(start_wall) - self.log.start_ns
        return log_ns

    def _links(self) -> dict[str, RecordedLink]:
        from daemon.replay.links import LinkClock
        from drivers.sick.clients import client_for

        recorded = self.log.lidars()
        links: dict[str, RecordedLink] = {}
        for name in self.config.enabled_sensors:
            if name not in recorded:
                self.result.notes.append(f"{name}: enabled in the configuration, but the log has no stream of it")
                continue
            sensor = self.config.sensors[name]
            options: dict[str, Any] = {}
            if sensor.kind == "ldmrs":
                options["stop_measure_on_shutdown"] = sensor.stop_on_exit
            client = client_for(name, sensor, clock=LinkClock(self.clock), on_scan=self._on_scan,
                                on_state=self._on_state, **options)
            links[name] = RecordedLink(client, self.clock, self.timers.at,
                                       has_startup=functools.partial(self._has_startup, name,
                                                                     recorded[name].protocol))
        for name in recorded:
            if name not in links and name not in self.config.enabled_sensors:
                self.result.notes.append(f"{name}: recorded, but not an enabled sensor of the configuration: "
                                         "left out")
        return links

    def _has_startup(self, sensor: str, protocol: str | None, connection: int) -> bool:
        """Whether the recording of `sensor`'s connection, which begins now, holds its start-up exchange: its
        first bytes, read ahead (a chunk or two), are replies or scans."""
        head = bytearray()
        for chunk in self.log.messages(start_ns=self.clock.monotonic_ns(), end_ns=self.window.end_ns,
                                       topics=[lidar_topic(sensor)]):
            assert isinstance(chunk, LidarChunk)
            if chunk.connection != connection:
                continue
            head += chunk.data
            if protocol == "ldmrs":
                if _ldmrs_reply_in(bytes(head)):
                    return True
            else:
                verdict = startup_recorded(protocol, bytes(head))
                if verdict is not None:
                    return verdict
            if len(head) >= STARTUP_HEAD_BYTES:
                break
        return False

    # ------------------------------------------------------------------------------------------- run
    def run(self, writer: Any = None) -> FastResult:
        """Replay the window; every kept output goes to `writer` (a `DriveLogWriter`) too, if given."""
        from daemon.runtime.cycle import PlanningCycle

        config = self.config
        self._writer = writer
        planning = PlanningCycle(config, timer=lambda: 0) if config.enabled_sensors else None
        self.nav = nav = Navigator(config, planning)
        self.links = links = self._links()
        can_topics = [info.topic for info in self.log.channels().values() if info.kind == "can"]
        bus = self._choose_bus(can_topics)
        self.vehicle = _RecordedVehicle(config, self.clock) if bus is not None else None
        self._no_can = VehicleStateTracker(config.vehicle, config.freshness)
        fallback_ns = seconds_to_ns(config.daemon.fallback_cycle_s)
        self.cycle_timer = CycleTimer(fallback_ns)
        start = self._tasks_start()
        self._health_next_ns = 0
        self.timers.at(start, self._health_task)
        if nav.planning is not None:
            self.timers.at(start, self._cycle_task)
        self.dashboard_period_ns = seconds_to_ns(1.0 / config.daemon.dashboard_hz)
        self._dashboard_builder: Any = None
        self._dashboard_shown = -1
        self.timers.at(start + self.dashboard_period_ns, self._dashboard_task)
        topics = [lidar_topic(n) for n in links] + ([can_topic(bus)] if bus is not None else [])
        clock, timers, deadlines, vehicle = self.clock, self.timers, self.timers.heap, self.vehicle
        for message in self._inputs(topics):  # tens of thousands a second of drive: kept lean
            t = message.recv_ns
            if deadlines and deadlines[0][0] <= t:
                timers.run_until(t)
            if t > clock.monotonic_ns():
                clock.set(t)
            if isinstance(message, LidarChunk):
                links[message.sensor].receive(message)
            elif vehicle is not None and isinstance(message, CanFrame):
                vehicle.receive(message.message)
        timers.run_until(self.window.end_ns - 1)
        for link in links.values():
            link.finish()
        return self._final()

    def _tasks_start(self) -> int:
        """When the daemon's own tasks (cycles, health, dashboard) begin: where the recorded daemon's did, known
        from its first health message (published as they start), when the window holds it; else at the
        window's start (a log from `atlascar2 record` or an import)."""
        topic = f"{self.prefix}/health"
        if topic in {info.topic for info in self.log.channels().values()}:
            for record in self.log.messages(start_ns=self.window.start_ns, end_ns=self.window.end_ns,
                                            topics=[topic]):
                return record.recv_ns
        return self.window.start_ns

    def _inputs(self, topics: list[str]) -> Iterator[Any]:
        if not topics:
            return iter(())
        return self.log.messages(start_ns=self.window.start_ns, end_ns=self.window.end_ns, topics=topics)

    def _choose_bus(self, can_topics: list[str]) -> str | None:
        buses = sorted(topic.removeprefix("/can/") for topic in can_topics)
        if not buses:
            self.result.notes.append("the log has no CAN frames: no vehicle speed, so no decisions")
            return None
        if self.config.can.channel in buses:
            return self.config.can.channel
        if len(buses) > 1:
            self.result.notes.append(f"several CAN buses ({', '.join(buses)}): replaying {buses[0]}")
        return buses[0]

    def _final(self) -> FastResult:
        result, nav = self.result, self.nav
        result.cycles, result.decisions, result.degraded = nav.cycles, nav.decisions, nav.degraded
        result.holds, result.cycle_errors = nav.holds, nav.errors
        result.scans = {name: link.client.scans for name, link in self.links.items()}
        result.can_frames = self.vehicle.frames if self.vehicle is not None else 0
        result.startups = {name: link.sessions for name, link in self.links.items()}
        result.failed_startups = {name: link.failed_startups for name, link in self.links.items()
                                  if link.failed_startups}
        result.log_seconds = self.window.span_ns / NS_PER_S
        return result

    # ----------------------------------------------------------------------------------------- inputs
    def _on_scan(self, received: ReceivedScan[Any]) -> None:
        nav = self.nav
        if nav.offer(received):
            now = self.clock.monotonic_ns()
            if self.cycle_timer.trigger(now):
                self._cycle(received.sensor)
            else:  # coalesced: the cycle task wakes now
                self.timers.at(self.cycle_timer.wake_ns, self._cycle_task)

    def _on_state(self, change: StateChange) -> None:
        self.nav.health.link_state(change.sensor, change.state.value, change.reason)

    def vehicle_state(self) -> VehicleState:
        if self.vehicle is not None:
            return self.vehicle.state()
        return self._no_can.snapshot(self.clock.monotonic_ns())

    # ------------------------------------------------------------------------------------------ tasks
    def _publish(self, outputs: Outputs) -> None:
        now = self.clock.monotonic_ns()
        for key, message in outputs:
            if key in self.keys:
                self._emit(key, message, now)

    def _emit(self, key: str, message: Message, now: int) -> None:
        payload = encode(message)
        self.result.outputs.append((key, now, payload))
        if self._writer is not None:
            self._writer.write_json(f"{self.prefix}/{key}", payload, now)

    def _cycle(self, trigger: str) -> None:
        nav, clock = self.nav, self.clock
        now = clock.monotonic_ns()
        self.cycle_timer.began(now)
        try:
            result = nav.cycle(now, self.vehicle_state(), trigger)
            self._publish(nav.decide(result, clock.wall_ns()))
            self._publish(nav.warn(result, clock.wall_ns()))
        except Exception as exc:  # as in the service: counted, reported, the next cycle goes on
            nav.cycle_failed(exc, now)
            if nav.errors == 1:
                log.exception("planning cycle failed in replay")

    def _cycle_task(self) -> None:
        timer, now = self.cycle_timer, self.clock.monotonic_ns()
        if now < timer.wake_ns:
            return  # an earlier wake-up that was moved on
        what = timer.wake(now)
        if what == "trigger":
            self._cycle(self.nav.trigger or "timer")
        elif what == "timer":
            self._cycle("timer")
        self._publish(self.nav.tick(now, self.clock.wall_ns()))
        timer.rearm(now)
        self.timers.at(timer.wake_ns, self._cycle_task)

    def _health_task(self) -> None:
        nav, now = self.nav, self.clock.monotonic_ns()
        for name, link in self.links.items():
            nav.link_counters(name, link.client)
        bad = self.vehicle.listener.bad_frames if self.vehicle is not None else 0
        nav.health.vehicle(self.vehicle_state(), bad_frames=bad)
        if now >= self._health_next_ns or nav.health.changed:
            self._health_next_ns = now + seconds_to_ns(1.0 / self.config.daemon.health_hz)
            self._publish([("health", nav.health.snapshot(now, self.clock.wall_ns()))])
        self.timers.at(now + HEALTH_POLL_NS, self._health_task)

    def _dashboard_task(self) -> None:
        nav, clock = self.nav, self.clock
        wall, now = clock.wall_ns(), clock.monotonic_ns()
        self._publish([("vehicle", Navigator.vehicle_report(self.vehicle_state(), wall)), *nav.min_dist(wall)])
        latest = nav.latest
        if self.dashboard and nav.planning is not None and latest is not None and latest.seq != self._dashboard_shown:
            if self._dashboard_builder is None:
                from daemon.runtime.dashboard import Dashboard

                self._dashboard_builder = Dashboard(self.config)
            self._dashboard_shown = latest.seq
            self._publish(self._dashboard_builder.build(latest, wall))
        self.timers.at(now + self.dashboard_period_ns, self._dashboard_task)


REPLAY_METADATA = "atlascar2.replay"


def replay_to_file(log: DriveLog, config: AppConfig, output: str | Path | None, *, start_s: float | None = None,
                   end_s: float | None = None, dashboard: bool = False, config_source: str | None = None,
                   overrides: list[str] | None = None, keys: tuple[str, ...] | None = None) -> FastResult:
    """Replay `log` and, with `output`, write what the daemon published into a drive log of its own: the
    published keys, the configuration replayed with, and `atlascar2.replay` (the log replayed, the `--set`
    changes, the counts). Nothing in it depends on the host or the hour: the same log, configuration and
    window give the same bytes."""
    from daemon.core.config import dump_config
    from daemon.recording.writer import DriveLogWriter

    replay = FastReplay(log, config, start_s=start_s, end_s=end_s, dashboard=dashboard, keys=keys)
    if output is None:
        return replay.run()
    recording = log.recording
    start_wall = recording.get("start_wall_ns", "")
    writer = DriveLogWriter(output, config_yaml=dump_config(config), config_source=config_source,
                            clock=recording.get("clock", "monotonic"),  # type: ignore[arg-type]  # the log's own
                            start_wall_ns=int(start_wall) if start_wall.isdigit() else None, fsync=False,
                            session=f"replay of {recording.get('session', '')}".strip())
    try:
        result = replay.run(writer)
        writer.add_metadata(REPLAY_METADATA, {
            "log": ", ".join(str(f.path) for f in log.files), "overrides": json.dumps(overrides or []),
            "window_ns": f"{replay.window.start_ns}-{replay.window.end_ns}", "summary": result.summary(),
            "notes": json.dumps(result.notes)})
    finally:
        writer.close()
    return result
