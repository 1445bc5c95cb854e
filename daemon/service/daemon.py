"""`NavDaemon`: the process that runs in the car (`atlascar2 run`).

One asyncio loop: a task per lidar link (`drivers.sick.clients.client_for`), the CAN driver (its notifier on
this loop), and the daemon's own tasks:

- cycles: each scan of the trigger sensor (`daemon.trigger`, default the first LMS1xx, 50 Hz) starts a
  planning cycle on the newest scan of every sensor (`daemon.runtime.navigator.Navigator`); while the trigger
  sensor is silent, a cycle still runs every `daemon.fallback_cycle_s`, so degraded mode or the hold and its
  warning are published instead of silence. Triggers that arrive during a cycle coalesce into one (latest
  wins): a flood never queues cycles.
- dashboard: at `daemon.dashboard_hz`, the vehicle state; and hypotheses, obstacles, free space and grid of the
  newest cycle, built in a worker thread (off the planning path) and published while someone subscribes to
  them; with nobody subscribed they are built only when a query asks for them (in Zenoh's thread);
- health: at `daemon.health_hz` and on every state change; the `status` answer is refreshed with it;
- garbage collection: after each cycle, what CPython's thresholds call for (`daemon.service.collector`), with
  everything alive after start-up frozen out of the collector's view;
- systemd: READY=1 once every sensor streams and the speed is known (or after `daemon.ready_timeout_s`, with
  a degraded STATUS=), STATUS= on every state change, WATCHDOG=1 only while cycles complete
  (`daemon.stall_limit_s`), STOPPING=1 on the way out.

`request_stop()` (SIGTERM, SIGINT) ends `run()`: the links stop (each LMS unsubscribed, each LD-MRS told to
stop measuring, where `stop_on_exit`), the CAN driver stops, the Zenoh session is undeclared and closed.

With `recording` (`atlascar2 run --record DIR`, `daemon.service.recording`), every lidar byte, every CAN
frame and the recorded published keys go to a drive log. The hooks are few and marked: the lidar and CAN
taps, `publish`, health (a `recorder` component) and shutdown; a full disk stops the recording, never this.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
import time
from collections.abc import Awaitable, Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from daemon.core.clock import NS_PER_S, Clock, SystemClock, seconds_to_ns
from daemon.core.config.schema import AppConfig
from daemon.runtime.messages import KEYS, EffectiveConfig, Message
from daemon.runtime.navigator import Navigator, Outputs
from daemon.runtime.schedule import MIN_INLINE_GAP_NS
from daemon.service.collector import CycleCollector
from daemon.service.notify import Notifier
from daemon.service.publisher import ZenohApi
from daemon.service.recording import RecordingTap
from drivers.obd2.driver import CanDriver
from drivers.obd2.errors import CanDriverError
from drivers.obd2.state import VehicleState, VehicleStateTracker
from drivers.sick.clients import client_for
from drivers.sick.link import LinkState, ReceivedScan, SensorLink, StateChange

log = logging.getLogger(__name__)

STOP_BUDGET_S = 1.2
"""The links' goodbyes (unsubscribe, stop measuring) get this long in all: SIGTERM ends within 2 s."""
CAN_RETRY_S = 2.0
TASKS_STOP_S = 0.3
RECORDING_CLOSE_S = 1.0
"""The recorder's last chunk and summary are written within this (a few ms); past it the file is left as a
crash leaves it, readable up to its last closed chunk."""
DASHBOARD_KEYS = ("hypotheses", "obstacles", "freespace")


async def _bounded(what: str, awaitable: Awaitable[object], timeout_s: float) -> None:
    """Await `awaitable` for at most `timeout_s`, then cancel it and say so (shutdown must not hang)."""
    task = asyncio.ensure_future(awaitable)
    done, _ = await asyncio.wait({task}, timeout=timeout_s)
    if not done:
        log.warning("stopping %s took longer than %g s: cancelled", what, timeout_s)
        # A gather cancelled here ends, whenever its children do, with CancelledError set as its exception;
        # nobody awaits it any more, so take that outcome when it comes (asyncio would log it with a traceback).
        task.add_done_callback(_outcome_taken)
        task.cancel()
        with contextlib.suppress(BaseException):
            await asyncio.wait({task}, timeout=0.1)
    elif not task.cancelled() and task.exception() is not None:
        log.warning("stopping %s failed: %s", what, task.exception())


def _outcome_taken(future: asyncio.Future[object]) -> None:
    if not future.cancelled():
        future.exception()


class NavDaemon:
    def __init__(self, config: AppConfig, *, clock: Clock | None = None, notifier: Notifier | None = None,
                 api: ZenohApi | None = None, can_bus: Any = None,
                 on_output: Callable[[str, Message], None] | None = None,
                 recording: RecordingTap | None = None) -> None:
        self.config = config
        self.clock: Clock = clock or SystemClock()
        self.notifier = notifier or Notifier.from_environment()
        self.api = api or ZenohApi(config.zenoh)
        self.on_output = on_output
        """Called with every published (key, message) too (tests, the demo's in-process view)."""
        self._can_bus = can_bus
        self.recording = recording
        self.nav: Navigator | None = None
        self.can: CanDriver | None = None
        self.links: dict[str, SensorLink[Any]] = {}
        self._states: dict[str, LinkState] = {}
        self._no_can = VehicleStateTracker(config.vehicle, config.freshness)
        self._can_error: str | None = None
        self._stop = asyncio.Event()
        self._trigger = asyncio.Event()
        self._coalesced = False
        """A trigger scan waits for the cycle task (`daemon.runtime.schedule`)."""
        self._tasks: list[asyncio.Task[None]] = []
        self._executor: ThreadPoolExecutor | None = None
        self._dashboard_view: Any = None  # a daemon.runtime.dashboard.Dashboard once planning
        self._dashboard_lock = threading.Lock()  # the worker thread and a query's Zenoh thread build with it
        self._dashboard_seq = -1  # the cycle of the dashboard messages kept for the queryable
        self._collector = CycleCollector()
        self.ready = False
        self.started_ns = self.clock.monotonic_ns()
        self.last_cycle_done_ns: int | None = None
        self._cycle_started_ns = 0
        self._failure_logged_ns = 0
        self._status_line = ""

    # --------------------------------------------------------------------------------------- lifecycle
    def request_stop(self) -> None:
        """End `run()` (safe from a signal handler)."""
        self._stop.set()

    async def run(self) -> None:
        """Start everything, run until `request_stop()`, then stop everything (also on errors)."""
        try:
            await self.start()
            await self._stop.wait()
        finally:
            await self.shutdown()

    async def start(self) -> None:
        config = self.config
        if self.recording is not None:
            self.recording.start()  # a recording that cannot start fails the start-up, before any JIT
        self.notifier.notify(STATUS="starting: compiling or loading the numba kernels")
        self.nav = Navigator(config)  # JIT and coverage before any socket opens
        if self.nav.planning is not None:
            from daemon.runtime.dashboard import Dashboard  # free space and grid: the planner's numba kernels

            self._dashboard_view = Dashboard(config)
            self.api.build_on_query(DASHBOARD_KEYS, self._dashboard_for_query)
        self.api.open()
        self.api.set_latest("config", EffectiveConfig(stamp_ns=self.clock.monotonic_ns(), wall_ns=self.clock.wall_ns(),
                                                      config=config.model_dump(mode="json", by_alias=True)))
        await self._start_can()
        if self.recording is not None and config.recording.can_frames == "all":
            try:
                self.recording.open_bus_reader()
            except CanDriverError as exc:  # the daemon's own CAN driver retries; the recording goes without
                log.error("recording: no CAN frames: %s", exc)
        for name in config.enabled_sensors:
            sensor = config.sensors[name]
            options: dict[str, Any] = {}
            if sensor.kind == "ldmrs":
                options["stop_measure_on_shutdown"] = sensor.stop_on_exit
            if self.recording is not None:
                options["on_bytes"] = self.recording.lidar(name)
            link = client_for(name, sensor, clock=self.clock, on_scan=self._on_scan, on_state=self._on_state,
                              **options)
            self.links[name] = link
            link.start()
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="atlascar2-dashboard")
        tasks = [(self._dashboard(), "dashboard"), (self._health(), "health"), (self._watchdog(), "watchdog"),
                 (self._ready(), "ready")]
        if self.nav.planning is not None:
            tasks.append((self._cycles(), "cycles"))
        else:
            log.warning("no lidar enabled: vehicle state and health only, no decisions")
        for coro, name in tasks:
            self._tasks.append(asyncio.create_task(coro, name=f"atlascar2-{name}"))
        if self.nav.planning is not None:
            self._collector.start()  # garbage collection after the cycles, not inside them
        self._status_line = ""
        self.notifier.notify(STATUS="waiting for sensors and CAN")

    async def _start_can(self) -> None:
        config = self.config
        try:
            self.can = CanDriver(config.can, config.vehicle, config.freshness, clock=self.clock, bus=self._can_bus,
                                 on_frame=self._can_tap())
            await self.can.start()
            self._can_error = None
        except CanDriverError as exc:
            self.can = None
            self._can_error = str(exc)
            log.error("%s; retrying every %g s", exc, CAN_RETRY_S)
            self._tasks.append(asyncio.create_task(self._retry_can(), name="atlascar2-can-retry"))

    def _can_tap(self) -> Callable[[Any, int], None] | None:
        """The recorder's tap on the driver's frames (`recording.can_frames: received`)."""
        rec = self.recording
        return rec.can_frame if rec is not None and self.config.recording.can_frames == "received" else None

    async def _retry_can(self) -> None:
        while self.can is None:
            await self.clock.sleep(CAN_RETRY_S)
            try:
                driver = CanDriver(self.config.can, self.config.vehicle, self.config.freshness, clock=self.clock,
                                   on_frame=self._can_tap())
                await driver.start()
            except CanDriverError as exc:
                self._can_error = str(exc)
                continue
            self.can, self._can_error = driver, None
            log.info("CAN bus open: %s:%s", self.config.can.interface, self.config.can.channel)

    async def shutdown(self) -> None:
        """Stop in the order that loses nothing: tasks, links (their goodbyes), CAN, Zenoh (explicitly).

        Every step is bounded, so that SIGTERM ends the process within 2 s whatever a driver does."""
        self.notifier.notify(STOPPING=1, STATUS="stopping")
        for task in self._tasks:
            task.cancel()
        await _bounded("the daemon's tasks", asyncio.gather(*self._tasks, return_exceptions=True), TASKS_STOP_S)
        self._tasks.clear()
        if self.links:
            await _bounded("the sensor links", asyncio.gather(*(link.stop() for link in self.links.values()),
                                                              return_exceptions=True), STOP_BUDGET_S)
        if self.can is not None:
            await _bounded("the CAN driver", self.can.stop(), TASKS_STOP_S)
            self.can = None
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None
        if self.recording is not None:  # its writer thread finishes the file; a bounded wait
            await asyncio.to_thread(self.recording.close, RECORDING_CLOSE_S)
        self._collector.stop()
        self.api.close()
        self.notifier.close()

    # ------------------------------------------------------------------------------------------ inputs
    def _on_scan(self, received: ReceivedScan[Any]) -> None:
        assert self.nav is not None
        if self.nav.offer(received):
            # The cycle runs here, in the trigger scan's delivery: no task switch between the scan and its
            # decision. A trigger sensor faster than MIN_INLINE_GAP_S (a flood) is coalesced by the cycle task.
            if self.clock.monotonic_ns() - self._cycle_started_ns >= MIN_INLINE_GAP_NS:
                self._cycle(received.sensor)
            else:
                self._coalesced = True
                self._trigger.set()

    def _on_state(self, change: StateChange) -> None:
        self._states[change.sensor] = change.state
        if self.nav is not None:
            self.nav.health.link_state(change.sensor, change.state.value, change.reason)

    def vehicle_state(self) -> VehicleState:
        if self.can is not None:
            return self.can.state()
        return self._no_can.snapshot(self.clock.monotonic_ns())

    # ------------------------------------------------------------------------------------------ output
    def publish(self, outputs: Outputs) -> None:
        for key, message in outputs:
            try:
                self.api.publish(key, message)
            except Exception:  # a publishing failure must not stop the planning
                log.exception("publishing %s failed", key)
            if self.on_output is not None:
                self.on_output(key, message)
            if self.recording is not None:
                self.recording.output(self.api.key(key), key, message, self.clock.monotonic_ns())

    # ------------------------------------------------------------------------------------------- tasks
    def _cycle(self, trigger: str) -> None:
        """One planning cycle now; the decision is published before the warnings are worked out."""
        assert self.nav is not None
        nav, clock = self.nav, self.clock
        now = clock.monotonic_ns()
        self._cycle_started_ns = now
        self._coalesced = False  # this cycle plans from the newest trigger scan: a waiting trigger is served
        try:
            result = nav.cycle(now, self.vehicle_state(), trigger)
            self.publish(nav.decide(result, clock.wall_ns()))
            self.publish(nav.warn(result, clock.wall_ns()))
        except Exception as exc:  # bad input or a bug: counted, reported, and the next cycle goes on
            nav.cycle_failed(exc, now)
            if nav.errors == 1 or now - self._failure_logged_ns >= NS_PER_S:  # a failing cycle fails 50 times/s
                log.exception("planning cycle failed (%d so far)", nav.errors)
                self._failure_logged_ns = now
            self._collector.after_cycle()
            return
        self.last_cycle_done_ns = clock.monotonic_ns()
        self._collector.after_cycle()

    async def _cycles(self) -> None:
        """Cycles the trigger scans did not run themselves: coalesced triggers and the fallback timer."""
        assert self.nav is not None
        fallback_ns = seconds_to_ns(self.config.daemon.fallback_cycle_s)
        while True:
            wait_ns = self._cycle_started_ns + fallback_ns - self.clock.monotonic_ns()
            try:
                await asyncio.wait_for(self._trigger.wait(), timeout=max(0.0, wait_ns / NS_PER_S))
                triggered = True
            except TimeoutError:
                triggered = False
            self._trigger.clear()
            if triggered and self._coalesced:
                self._cycle(self.nav.trigger or "timer")
            elif self.clock.monotonic_ns() - self._cycle_started_ns >= fallback_ns:
                self._cycle("timer")
            self.publish(self.nav.tick(self.clock.monotonic_ns(), self.clock.wall_ns()))
            await asyncio.sleep(0)

    def _build_dashboard(self, result: Any, wall_ns: int) -> Outputs:
        with self._dashboard_lock:
            outputs: Outputs = self._dashboard_view.build(result, wall_ns)
            self._dashboard_seq = result.seq
        return outputs

    def _dashboard_for_query(self) -> Outputs:
        """The dashboard's messages of the newest cycle for a query, unless the kept ones are of that cycle
        (Zenoh's thread: no Zenoh call here)."""
        result = None if self.nav is None else self.nav.latest
        if result is None or result.seq == self._dashboard_seq:
            return []
        return self._build_dashboard(result, self.clock.wall_ns())

    async def _dashboard(self) -> None:
        assert self.nav is not None and self._executor is not None
        period = 1.0 / self.config.daemon.dashboard_hz
        loop = asyncio.get_running_loop()
        shown = -1
        while True:
            await self.clock.sleep(period)
            wall = self.clock.wall_ns()
            self.publish([("vehicle", Navigator.vehicle_report(self.vehicle_state(), wall)),
                          *self.nav.min_dist(wall)])
            result = self.nav.latest
            if self._dashboard_view is None or result is None or result.seq == shown:
                continue
            # Nobody subscribed to the dashboard's keys (nor in this process): not built (the merged polygon
            # alone is a shapely union of ~10 ms); a query builds them (`_dashboard_for_query`).
            if self.on_output is None and not any(self.api.subscribed(k) for k in DASHBOARD_KEYS):
                continue
            shown = result.seq
            try:
                outputs = await loop.run_in_executor(self._executor, self._build_dashboard, result, wall)
            except Exception:
                log.exception("dashboard messages failed")
                continue
            self.publish(outputs)

    async def _health(self) -> None:
        assert self.nav is not None
        period_ns = seconds_to_ns(1.0 / self.config.daemon.health_hz)
        next_ns = 0
        while True:
            self._update_health()
            now = self.clock.monotonic_ns()
            if now >= next_ns or self.nav.health.changed:
                next_ns = now + period_ns
                wall = self.clock.wall_ns()
                health = self.nav.health.snapshot(now, wall)
                self.publish([("health", health)])
                self._notify_status(health.state)
            self.api.set_latest("status", self.nav.status(
                now, self.clock.wall_ns(), ready=self.ready, uptime_s=(now - self.started_ns) / NS_PER_S,
                keys=[self.api.key(k) for k in KEYS]))
            await self.clock.sleep(0.1)

    def _update_health(self) -> None:
        assert self.nav is not None
        nav = self.nav
        for name, link in self.links.items():
            nav.link_counters(name, link)
        bad = self.can.status().bad_frames if self.can is not None else 0
        nav.health.vehicle(self.vehicle_state(), bad_frames=bad, error=self._can_error)
        if self.recording is not None:
            rec = self.recording.status()
            nav.health.recorder(rec.state.value, rec.describe(), drops=rec.dropped,
                                device={"file": str(rec.files[-1]) if rec.files else str(self.recording.path)})

    def _notify_status(self, state: str) -> None:
        assert self.nav is not None
        latest = self.nav.latest
        if latest is None:
            line = "waiting for the first cycle"
        elif latest.holds:
            line = "no decision: " + "; ".join(h.reason for h in latest.holds)
        elif latest.left_out:
            line = f"degraded: planning without {', '.join(latest.left_out)}"
        else:
            line = f"planning on {', '.join(latest.used)}"
        line = f"{state}: {line}"
        if line != self._status_line:
            self._status_line = line
            self.notifier.notify(STATUS=line)

    async def _watchdog(self) -> None:
        interval = self.notifier.watchdog_interval_s
        if interval is None:
            return
        assert self.nav is not None
        if self.nav.planning is None:  # no cycles to watch: the loop's own liveness is what is fed
            while True:
                self.notifier.notify(WATCHDOG=1)
                await self.clock.sleep(interval)
        limit_ns = seconds_to_ns(self.config.daemon.stall_limit_s)
        warned = False
        while True:
            now = self.clock.monotonic_ns()
            done = self.last_cycle_done_ns
            if done is not None and now - done <= limit_ns:
                self.notifier.notify(WATCHDOG=1)
                warned = False
            elif done is not None and not warned:  # before the first cycle, start-up time is systemd's to bound
                log.error("no planning cycle completed for %.2f s: not feeding the systemd watchdog",
                          (now - done) / NS_PER_S)
                self.notifier.notify(STATUS=f"stalled: no cycle for {(now - done) / NS_PER_S:.1f} s")
                warned = True
            elif done is None:
                self.notifier.notify(WATCHDOG=1)  # starting: sensors not streaming yet is not a stall
            await self.clock.sleep(interval)

    async def _ready(self) -> None:
        started = time.monotonic()
        deadline = self.clock.monotonic_ns() + seconds_to_ns(self.config.daemon.ready_timeout_s)
        names = self.config.enabled_sensors
        while self.clock.monotonic_ns() < deadline:
            streaming = all(self._states.get(n) is LinkState.STREAMING for n in names)
            if streaming and self.vehicle_state().speed.value is not None:
                self.ready = True
                self.notifier.notify(READY=1, STATUS="ok: every sensor streams, vehicle speed known")
                log.info("ready after %.2f s: every sensor streams, vehicle speed known", time.monotonic() - started)
                return
            await self.clock.sleep(0.02)
        waiting = [n for n in names if self._states.get(n) is not LinkState.STREAMING]
        if self.vehicle_state().speed.value is None:
            waiting.append("vehicle speed")
        self.ready = True
        line = f"degraded: ready after {self.config.daemon.ready_timeout_s:g} s without {', '.join(waiting)}"
        log.warning(line)
        self.notifier.notify(READY=1, STATUS=line)
