"""The daemon against the emulated car over loopback: Zenoh out, degraded mode, stale speed, a late
subscriber, a flood, the systemd watchdog.

Each test runs `EmulatedCar` (lidar emulators on free loopback ports, the ECU emulator on a private python-can
`virtual` channel) and `NavDaemon` in this process, and reads the daemon through a real Zenoh client session
on a free loopback port, as `atlascar2 listen` does. Times are read from the messages' own stamps.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import socket
import statistics
from collections import Counter
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import pytest

from calibration import machine_slowdown
from daemon.commands.listener import Listener
from daemon.core.clock import NS_PER_S, SystemClock
from daemon.core.config import load_config
from daemon.core.config.schema import AppConfig
from daemon.runtime import messages as m
from daemon.service.daemon import NavDaemon
from daemon.service.notify import Notifier
from drivers.sick.ldmrs.codec import PARAM_SCAN_FREQUENCY
from ports import free_port
from sim.rig import EmulatedCar, Scenario

ROOT = Path(__file__).resolve().parents[2]
_channels = itertools.count()



def private_config(**daemon: object) -> AppConfig:
    """config/loopback.yaml on ports nobody else uses, a CAN channel of its own, a free Zenoh port."""
    config = load_config(ROOT / "config" / "loopback.yaml")
    sensors = {name: s.model_copy(update={"port": free_port()}) for name, s in config.sensors.items()}
    can = config.can.model_copy(update={"channel": f"daemon-test-{next(_channels)}"})
    zenoh = config.zenoh.model_copy(update={"listen": (f"tcp/127.0.0.1:{free_port()}",)})
    service = config.daemon.model_copy(update=daemon)
    return config.model_copy(update={"sensors": sensors, "can": can, "zenoh": zenoh, "daemon": service})


@dataclass
class Car:
    config: AppConfig
    rig: EmulatedCar
    daemon: NavDaemon
    listener: Listener
    received: list[tuple[int, str, Any]] = field(default_factory=list)
    triggers: list[int] = field(default_factory=list)
    """recv_ns of every trigger-sensor scan the daemon was offered."""
    held: list[int] = field(default_factory=list)
    """recv_ns of the trigger scan of every cycle that made no decision (a stale input: a hold, not a loss)."""

    def pump(self) -> None:
        clock = SystemClock()
        for key, payload in self.listener.poll():
            name = key.split("/", 1)[1]
            self.received.append((clock.monotonic_ns(), name, m.decode(name, payload)))

    def of(self, name: str, since_ns: int = 0) -> list[Any]:
        return [msg for at, key, msg in self.received if key == name and at >= since_ns]

    async def wait(self, predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = asyncio.get_running_loop().time() + timeout_s * machine_slowdown()
        while not predicate():
            self.pump()
            if asyncio.get_running_loop().time() > deadline:
                pytest.fail(f"{what}: not within {timeout_s} s", pytrace=False)
            await asyncio.sleep(0.02)

    async def run_for(self, seconds: float) -> None:
        end = asyncio.get_running_loop().time() + seconds
        while asyncio.get_running_loop().time() < end:
            self.pump()
            await asyncio.sleep(0.02)
        self.pump()


@contextlib.asynccontextmanager
async def running_car(config: AppConfig, notifier: Notifier | None = None, keys: str = "**") -> AsyncIterator[Car]:
    clock = SystemClock()
    rig = EmulatedCar(config, Scenario(faults=()), clock)
    daemon = NavDaemon(config, clock=clock, notifier=notifier or Notifier(None))
    listener = Listener(list(config.zenoh.listen), config.zenoh.key_prefix, keys)
    await rig.start()
    task = asyncio.create_task(daemon.run())
    car = Car(config, rig, daemon, listener)
    try:
        await car.wait(lambda: daemon.ready or task.done(), 60.0, "the daemon ready")
        if task.done():
            await task
        assert daemon.nav is not None
        offer = daemon.nav.offer

        def recording(received: Any) -> bool:
            is_trigger = offer(received)
            if is_trigger:
                car.triggers.append(received.recv_ns)
            return is_trigger

        daemon.nav.offer = recording  # type: ignore[method-assign]
        decide, recv = daemon.nav.decide, daemon.nav._recv_ns

        def deciding(result: Any, wall_ns: int) -> Any:
            outputs = decide(result, wall_ns)
            if not result.decided and result.trigger in recv:
                car.held.append(recv[result.trigger])
            return outputs

        daemon.nav.decide = deciding  # type: ignore[method-assign]
        rig.go(clock.monotonic_ns())
        await asyncio.to_thread(listener.open)
        yield car
    finally:
        listener.close()
        daemon.request_stop()
        await asyncio.wait_for(task, 10.0)  # the daemon's shutdown is bounded (2 s): this only guards the test
        await rig.stop()


async def test_a_decision_arrives_on_zenoh_for_every_trigger_scan() -> None:
    config = private_config()
    async with running_car(config) as car:
        await car.wait(lambda: bool(car.of("decision")), 10.0, "a first decision")
        start = car.of("decision")[0].stamp_ns
        await car.run_for(2.0)
        end = car.of("decision")[-1].stamp_ns - NS_PER_S // 5  # what is still in flight is not missing
        assert car.daemon.nav is not None
        overwritten = car.daemon.nav.mailboxes["lms_left"].overwritten
    decisions = [d for d in car.of("decision") if d.trigger == "lms_left"]
    # A scan is known by its receive time; two scans completed by one socket read share it (a loaded machine
    # reads them together), so scans and decisions are counted per receive time: at most one decision each.
    by_scan = Counter(d.trigger_recv_ns for d in decisions)
    offered = Counter(car.triggers)
    assert not by_scan - offered, f"decisions for scans never offered, or two from one scan: {by_scan - offered}"
    expected = Counter(t for t in car.triggers if start <= t <= end)
    assert expected.total() >= 50  # 2 s of a 50 Hz trigger
    # A cycle that held (an input past its freshness limit on a starved machine: no decision, by design) is
    # counted by the daemon; its scan is accounted for, not lost.
    missing = (expected - by_scan - Counter(car.held)).total()
    # A scan that arrives while the loop is busy is folded into the next cycle (latest wins): how many depends
    # on the machine's load, but each one is accounted for, replaced in the trigger sensor's mailbox before a
    # cycle took it, never lost.
    assert missing <= overwritten, f"{missing} of {expected.total()} trigger scans without a decision, " \
                                   f"{overwritten} replaced, {len(car.held)} cycles held"
    assert missing <= expected.total() // 2, f"{missing} of {expected.total()} trigger scans without a decision"
    # on a loaded machine a late LD-MRS scan (12.5 Hz) may now and then leave a decision degraded: it says so
    full = [d for d in decisions if d.status == "full"]
    assert len(full) >= 0.9 * len(decisions)
    assert all(set(d.sensors_used) == set(config.enabled_sensors) and not d.sensors_left_out for d in full)
    assert all(d.sensors_left_out for d in decisions if d.status == "degraded")


async def test_a_stopped_lidar_gives_degraded_decisions_then_full_ones_when_it_returns() -> None:
    config = private_config()
    limit = config.freshness.lidar_s
    async with running_car(config) as car:
        await car.wait(lambda: len(car.of("decision")) > 20, 10.0, "decisions")
        emulator = car.rig.emulators["lms_right"]
        emulator.refuse_for(1.5)  # connections dropped, none accepted for 1.5 s
        stopped_ns = SystemClock().monotonic_ns()
        await car.wait(lambda: any("lms_right" in d.sensors_left_out for d in car.of("decision")), 5.0,
                       "decisions without lms_right")
        await car.wait(lambda: any("lms_right" in d.sensors_used and d.stamp_ns > stopped_ns + 1.5 * NS_PER_S
                                   for d in car.of("decision")), 15.0, "lms_right used again after its return")
        await car.wait(lambda: any(w.code == "sensor_degraded" for msg in car.of("warnings") for w in msg.active),
                       2.0, "the sensor_degraded warning")
    decisions = car.of("decision")
    after = [d for d in decisions if d.stamp_ns > stopped_ns]
    # On a loaded machine another sensor's scan may now and then be late too: each decision is judged by what it
    # says of lms_right, and a degraded one always names what it left out.
    assert all(d.sensors_left_out for d in decisions if d.status == "degraded")
    gone = next(i for i, d in enumerate(after) if "lms_right" in d.sensors_left_out)
    first = after[gone]
    period_s = statistics.median((b.stamp_ns - a.stamp_ns) / NS_PER_S for a, b in itertools.pairwise(decisions[:20]))
    age = first.sensors_left_out["lms_right"]
    assert age is not None and limit < age <= limit + 2 * period_s + 0.01 * machine_slowdown()
    back = next(i for i, d in enumerate(after) if i > gone and "lms_right" in d.sensors_used)
    # from the first decision without it to its return, no decision claims the missing sensor or calls itself full
    assert all(d.status == "degraded" and "lms_right" in d.sensors_left_out and "lms_right" not in d.sensors_used
               for d in after[gone:back])
    assert all("lms_right" in d.sensors_used for d in after[back:])  # once back, it stays


async def test_stale_speed_stops_decisions_and_raises_the_warning_until_can_returns() -> None:
    config = private_config()
    async with running_car(config) as car:
        await car.wait(lambda: bool(car.of("decision")), 10.0, "decisions")
        car.rig.silence_ecu()
        silenced_ns = SystemClock().monotonic_ns()

        def no_decision_warned() -> bool:
            return any(w.code == "no_decision" and "vehicle speed" in w.text
                       for msg in car.of("warnings") for w in msg.active)

        await car.wait(no_decision_warned, 5.0, "the no_decision warning")
        await car.run_for(0.5)
        warned = next(w for msg in car.of("warnings") for w in msg.active if w.code == "no_decision")
        assert warned.level == "warning" and warned.figures["inputs"] == "vehicle_speed"
        limit_ns = int(config.freshness.speed_s * NS_PER_S)
        late = [d for d in car.of("decision") if d.stamp_ns > silenced_ns + limit_ns + NS_PER_S // 10]
        assert late == [], "a decision from a stale speed"
        assert any(h.components["can"].state == "stale" for h in car.of("health"))
        car.rig.resume_ecu()
        resumed_ns = SystemClock().monotonic_ns()
        await car.wait(lambda: bool(car.of("decision", resumed_ns)), 5.0, "decisions after CAN returns")


async def test_a_late_subscriber_gets_the_latest_state_from_the_queryable() -> None:

    config = private_config()
    async with running_car(config) as car:
        await car.wait(lambda: len(car.of("hypotheses")) >= 2 and bool(car.of("health")), 10.0, "dashboard messages")
        late = Listener(list(config.zenoh.listen), config.zenoh.key_prefix)
        try:
            replies = dict(await asyncio.to_thread(late.open))
            alive = await asyncio.to_thread(lambda: [str(r.ok.key_expr) for r in late.session.liveliness().get(
                f"{config.zenoh.key_prefix}/**", timeout=2.0) if r.ok is not None])
            only_config = await asyncio.to_thread(lambda: [str(r.ok.key_expr) for r in late.session.get(
                f"{config.zenoh.key_prefix}/config", timeout=2.0) if r.ok is not None])
        finally:
            late.close()
    prefix = config.zenoh.key_prefix
    expected = {"decision", "min_dist_to_obstacles", "vehicle", "health", "hypotheses", "obstacles", "freespace",
                "status", "config"}
    assert expected <= {key.split("/", 1)[1] for key in replies}
    decoded = {key.split("/", 1)[1]: m.decode(key.split("/", 1)[1], payload) for key, payload in replies.items()}
    assert decoded["status"].cycles > 0 and decoded["status"].ready  # type: ignore[attr-defined]
    assert decoded["config"].config["zenoh"]["key_prefix"] == prefix  # type: ignore[attr-defined]
    assert decoded["hypotheses"].road_wheel_deg[0] == 0.0  # type: ignore[attr-defined]  # thesis order
    grid = decoded["freespace"]
    assert grid.grid_cols * grid.grid_rows > 0 and grid.rings_cm  # type: ignore[attr-defined]
    assert alive == [f"{prefix}/alive"] and only_config == [f"{prefix}/config"]
    assert msgspec.json.decode(replies[f"{prefix}/decision"])["version"] == m.API_VERSION


def _kept_seq(car: Car, key: str) -> int | None:
    payload = car.daemon.api.latest(key)
    return None if payload is None else m.decode(key, payload).seq  # type: ignore[attr-defined]


async def test_with_nobody_subscribed_the_dashboard_messages_are_built_only_for_a_query() -> None:
    config = private_config()
    dashboard_keys = ("hypotheses", "obstacles", "freespace")
    async with running_car(config, keys="decision") as car:  # its listener's opening query came first
        await car.wait(lambda: len(car.of("decision")) > 10, 10.0, "decisions")
        kept = {k: _kept_seq(car, k) for k in dashboard_keys}
        await car.run_for(1.5)  # several dashboard periods, decisions meanwhile
        assert car.daemon.api.latest("vehicle") is not None  # the dashboard task runs
        assert {k: _kept_seq(car, k) for k in dashboard_keys} == kept  # but builds nothing nobody watches
        late = Listener(list(config.zenoh.listen), config.zenoh.key_prefix)
        try:
            replies = dict(await asyncio.to_thread(late.open))
        finally:
            late.close()
        newest = car.of("decision")[-1].seq
    prefix = config.zenoh.key_prefix
    decoded = {k: m.decode(k, replies[f"{prefix}/{k}"]) for k in dashboard_keys}
    seqs = {d.seq for d in decoded.values()}  # type: ignore[attr-defined]
    assert len(seqs) == 1 and seqs.pop() >= newest - 5  # the newest cycle's, built for the query
    assert decoded["freespace"].rings_cm and decoded["obstacles"].xy_cm  # type: ignore[attr-defined]


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096


async def test_a_flood_from_one_sensor_neither_grows_memory_nor_delays_the_others() -> None:
    config = private_config()
    async with running_car(config) as car:
        await car.wait(lambda: len(car.of("decision")) > 20, 10.0, "decisions")
        assert car.daemon.nav is not None
        ldmrs = car.rig.emulators["ldmrs"]
        nav = car.daemon.nav
        box = nav.mailboxes["ldmrs"]
        before_puts, before_over, before_cycles = box.puts, box.overwritten, nav.cycles
        ldmrs.parameters.values[PARAM_SCAN_FREQUENCY] = 256 * 500  # fault: 40 times its real rate (1/256 Hz)
        flood_ns = SystemClock().monotonic_ns()
        await car.run_for(1.0)
        rss_start = _rss_bytes()
        # The emulator shares the machine: on a slow one its flood is slower, so it is waited for by count
        # (five times what 3 s at the real 12.5 Hz would bring), not by time.
        await car.wait(lambda: box.puts - before_puts > 5 * 3 * 12.5, 3.0, "an LD-MRS flood")
        await car.run_for(1.0)
        rss_end = _rss_bytes()
        ldmrs.parameters.values[PARAM_SCAN_FREQUENCY] = 3200  # 12.5 Hz again
        flooded, cycles = box.puts - before_puts, nav.cycles - before_cycles
    # latest wins, nothing queued: every flooded scan was planned on by a cycle (one at most each) or replaced
    assert box.overwritten - before_over >= flooded - cycles - 1
    assert rss_end - rss_start < 30 * 2**20, f"memory grew {(rss_end - rss_start) / 2**20:.1f} MiB under a flood"
    during = [d for d in car.of("decision") if d.stamp_ns > flood_ns + NS_PER_S // 2 and d.trigger == "lms_left"]
    assert len(during) > 50, "the trigger sensor's cycles stopped"
    delay_ms = statistics.median((d.stamp_ns - d.trigger_recv_ns) / 1e6 for d in during)
    assert delay_ms < 10.0 * machine_slowdown(), f"cycles start {delay_ms:.1f} ms after their trigger scan"


async def test_the_watchdog_is_fed_while_cycles_complete_and_not_when_they_stall(tmp_path: Path) -> None:
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.setblocking(False)
    got: list[tuple[int, str]] = []

    def drain() -> list[str]:
        with contextlib.suppress(BlockingIOError):
            while True:
                got.append((SystemClock().monotonic_ns(), sock.recv(4096).decode()))
        return [text for _, text in got]

    # Read as systemd does, whenever a datagram is there: the socket queues only 10, and what does not fit is
    # dropped by the daemon (READY=1 included), while the test is busy starting it up.
    loop = asyncio.get_running_loop()
    loop.add_reader(sock.fileno(), drain)
    config = private_config(stall_limit_s=0.3)
    notifier = Notifier(path, watchdog_usec=200_000)  # a ping every 0.1 s
    try:
        async with running_car(config, notifier) as car:
            await car.wait(lambda: any("READY=1" in t for t in drain()), 5.0, "READY=1")
            await car.wait(lambda: sum(t == "WATCHDOG=1" for t in drain()) >= 5, 5.0, "watchdog pings")
            assert car.daemon.nav is not None
            real_cycle = car.daemon.nav.cycle

            def stalled(*args: object, **kwargs: object) -> Any:
                raise RuntimeError("planning stalled (test)")

            car.daemon.nav.cycle = stalled  # type: ignore[method-assign]
            stall_ns = SystemClock().monotonic_ns()
            await car.wait(lambda: any(t.startswith("STATUS=stalled") for t in drain()), 5.0, "STATUS=stalled")
            await car.run_for(0.6)
            drain()
            quiet_from = stall_ns + int(0.3 * NS_PER_S) + int(0.1 * NS_PER_S)  # the limit, then one ping period
            assert not [at for at, t in got if t == "WATCHDOG=1" and at > quiet_from], "fed while stalled"
            car.daemon.nav.cycle = real_cycle  # type: ignore[method-assign]
            resumed_ns = SystemClock().monotonic_ns()
            await car.wait(lambda: any(t == "WATCHDOG=1" and at > resumed_ns for at, t in (drain() and got)),
                           5.0, "the watchdog fed again")
            health = [h for h in car.of("health") if h.components["planner"].state == "error"]
            assert health and "planning stalled (test)" in health[0].components["planner"].reason
        assert any(t.startswith("STOPPING=1") for t in drain())
    finally:
        loop.remove_reader(sock.fileno())
        sock.close()
