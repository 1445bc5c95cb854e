"""asyncio client of a SICK LMS1xx (LMS151/LMS111) over CoLa-A or CoLa-B.

The start-up exchange follows the real one in `lms111_colab_20210302.json` (as SICK's sick_scan_xd does it):

1. `sMN SetAccessMode 03 F4724744` -> `sAN SetAccessMode 1` (log in as authorized client, user level 3, which
   every write below needs). Sent again every `login_retry_s` (0.2 s) until answered within
   `request_timeout_s`: after a stall the link reconnects while the device may still be hung, and the log-in
   should succeed as soon as it recovers, not a whole timeout later. Logging in again is harmless; a late
   duplicate `sAN SetAccessMode` is ignored. A refused password is a `SettingRefused`.
2. Identity and state: `DeviceIdent`, `SerialNumber`, `FirmwareVersion`, `SCdevicestate`, `ODoprh`, `ODpwrc`,
   `LocationName` (`identity`). A read the device refuses (`sFA`) or leaves unanswered is logged and start-up
   goes on: these are reports, not settings.
3. Every setting of `drivers.sick.lms.setup`: the scan configuration (`mLMPsetscancfg`, 50 Hz at 0.5 deg or
   25 Hz at 0.25 deg, if `scan_frequency_hz` is set), the output range (`LMPoutputRange`), the scan data
   configuration (`LMDscandatacfg`: first echo, RSSI if asked, time block, every scan) and the stored filters
   (`LFPmeanfilter`, `LFPparticle`, `MSsuppmode`; off by default): read, written if they differ, read back
   (`drivers.sick.settings`). A refusal or another value read back fails the exchange with `SettingRefused`
   naming the variable, the value and the device's answer (the link then retries only after the longer
   refusal backoff); a filter the device lacks is harmless when it is wanted off.
4. With `save_to_device` and something changed: `sMN mEEwriteall` (the settings survive a power cycle).
5. `sMN LMCstartmeas` -> `sAN LMCstartmeas 0`; `sMN Run` -> `sAN Run 1`
6. `sRN STlms` until the status is 7 (measuring and ready), for up to `ready_timeout_s` (45 s: a scan
   configuration change takes about 30 s; a poll left unanswered meanwhile is asked again).
7. `sEN LMDscandata 1` -> `sEA LMDscandata 1`; then `sSN LMDscandata` every scan.

Any other `sFA <code>` reply fails the exchange with a DeviceError naming the step and the code (state ERROR,
then reconnect). `inspect()` (the `atlascar2 sensors` command) runs steps 2 and the reads of 3 only, without
logging in, unless applying.

While streaming, scans go to `on_scan` as `ReceivedScan[LmsScan]` whose `sweep_ns` is the scan's device time
(us since start-up, u32, unwrapped) mapped to the host monotonic clock by a `DeviceClockMapper`; other
telegrams go to `on_message` (unknown ones as RawTelegram); `sFA` is reported as a device error; undecodable
telegrams are logged and counted, never fatal.
"""

from __future__ import annotations

import dataclasses
import logging
from collections import deque
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

from daemon.core.clock import Clock
from daemon.core.lidars import LMS_MAX_RANGE_M, MIN_RANGE_M
from drivers.sick.drain import decoded_frames
from drivers.sick.errors import DeviceError, LinkTimeout, ProtocolError, SettingRefused
from drivers.sick.health import DeviceIdentity, SettingCheck
from drivers.sick.link import Connection, SensorLink
from drivers.sick.lms import scan as lms_scan
from drivers.sick.lms import telegrams as T
from drivers.sick.lms.framing import Frame, Framing, make_framer
from drivers.sick.lms.kernels import xor_fold
from drivers.sick.lms.scan import LmsScan
from drivers.sick.lms.setup import LmsSetup, lms_settings
from drivers.sick.settings import Reconciler
from drivers.sick.timesync import DeviceClockMapper

log = logging.getLogger(__name__)

_U32 = 1 << 32
R = TypeVar("R")


class DeviceTimeUnwrapper:
    """Unwraps the u32 microsecond counter (wraps every 71.6 min) into seconds since start-up."""

    def __init__(self) -> None:
        self._last: int | None = None
        self._wraps = 0

    def reset(self) -> None:
        self._last = None
        self._wraps = 0

    def seconds(self, raw_us: int) -> float:
        if self._last is not None and raw_us < self._last and self._last - raw_us > _U32 // 2:
            self._wraps += 1
        self._last = raw_us
        return (self._wraps * _U32 + raw_us) / 1e6


class LmsClient(SensorLink[LmsScan]):
    """One LMS1xx: configure it, stream its scans, survive every kind of link failure."""

    def __init__(self, host: str, port: int | None = None, *, framing: Framing = "cola-b", name: str = "lms",
                 clock: Clock | None = None,
                 on_scan: Callable[[Any], None] | None = None, on_state: Callable[[Any], None] | None = None,
                 on_message: Callable[[T.Message], None] | None = None,
                 min_range_m: float = MIN_RANGE_M, max_range_m: float = LMS_MAX_RANGE_M,
                 scan_frequency_hz: float | None = None, rssi: bool = False, setup: LmsSetup | None = None,
                 request_timeout_s: float = 1.0, login_retry_s: float | None = 0.2,
                 ready_timeout_s: float = 45.0, ready_poll_s: float = 0.2, **link_options: Any) -> None:
        if setup is None:
            setup = LmsSetup(scan_frequency_hz=scan_frequency_hz, rssi=rssi)  # ValueError if impossible
        elif scan_frequency_hz is not None or rssi:
            raise ValueError("give scan_frequency_hz and rssi in the setup, not beside it")
        if framing not in ("cola-a", "cola-b"):
            raise ValueError(f"framing {framing!r}: expected 'cola-a' or 'cola-b'")
        if request_timeout_s <= 0 or (login_retry_s is not None and login_retry_s <= 0):
            raise ValueError("request_timeout_s and login_retry_s must be positive (login_retry_s None: no retry)")
        super().__init__(host, port or (2111 if framing == "cola-a" else 2112), name=name, clock=clock,
                         on_scan=on_scan, on_state=on_state, **link_options)
        self.framing: Framing = framing
        self.on_message = on_message
        self.min_range_m = min_range_m
        self.max_range_m = max_range_m
        self.setup = setup
        self.request_timeout_s = request_timeout_s
        self.login_retry_s = login_retry_s
        """SetAccessMode, the first request of a connection, is resent this often until answered (None: never)."""
        self.ready_timeout_s = ready_timeout_s
        self.ready_poll_s = ready_poll_s
        self.framer = make_framer(framing, checksum=xor_fold)  # the decoder's kernels are compiled anyway
        self.clock_mapper = DeviceClockMapper()
        self._start_time = DeviceTimeUnwrapper()
        self._tx_time = DeviceTimeUnwrapper()
        self._pending: deque[tuple[T.Message, int]] = deque(maxlen=256)
        self.decode_errors = 0
        self._last_warning_ns = -(10**18)
        self._suppressed = 0
        self.scan_config: T.ScanConfig | None = None
        self.output_range: T.OutputRange | None = None

    @classmethod
    def from_config(cls, name: str, sensor: Any, **kwargs: Any) -> LmsClient:
        """A client for a `daemon.core.config.schema.Sensor` of kind `lms1xx`."""
        if sensor.kind != "lms1xx":
            raise ValueError(f"sensor {name!r} is a {sensor.kind}, not an lms1xx")
        kwargs.setdefault("ready_timeout_s", sensor.lms.ready_timeout_s)
        return cls(sensor.host, sensor.effective_port, framing=sensor.effective_protocol, name=name,
                   min_range_m=sensor.min_range_m, max_range_m=sensor.max_range_m,
                   setup=LmsSetup.from_config(sensor), connect_timeout_s=sensor.connect_timeout_s,
                   silence_timeout_s=sensor.silence_timeout_s, **kwargs)

    @property
    def scan_frequency_hz(self) -> float | None:
        return self.setup.scan_frequency_hz

    @property
    def rssi(self) -> bool:
        return self.setup.rssi

    # ------------------------------------------------------------------------------------- link hooks
    def warm_up(self) -> None:
        lms_scan.warm_up()

    def reset(self) -> None:
        self.framer.reset()
        self._pending.clear()
        self.clock_mapper.reset()
        self._start_time.reset()
        self._tx_time.reset()

    async def configure(self, conn: Connection) -> None:
        await self._exchange(conn, apply=True)

    async def visit(self, conn: Connection, apply: bool) -> None:
        await self._exchange(conn, apply)

    async def _exchange(self, conn: Connection, apply: bool) -> None:
        """Log in (if applying), identity, settings; then save, start and subscribe (if applying)."""
        reconciler = Reconciler(self.name, apply)
        device = _Requests(self, conn)
        try:
            if apply:
                await self._log_in(conn)
            await self._read_identity(device)
            for setting in lms_settings(self.setup, device):
                await reconciler.run(setting)
            if apply:
                if self.setup.save_to_device and reconciler.changed:
                    reconciler.note(await self._save_to_device(conn))
                await self._start(conn)
        finally:
            self.settings = tuple(reconciler.checks)

    async def _log_in(self, conn: Connection) -> None:
        level, (level_name, password) = 3, T.ACCESS_LEVELS[3]
        reply = await self._request(conn, T.SetAccessMode(level, password), T.MethodReply, "log in",
                                    resend_s=self.login_retry_s)
        if not reply.ok:
            raise SettingRefused("log in (SetAccessMode)", f"user level {level} ({level_name})",
                                 f"sAN SetAccessMode {reply.status}: the password was not accepted")

    async def _read_identity(self, device: _Requests) -> None:
        """Who the device is and how it is; a read it refuses or leaves unanswered is only logged."""
        values: dict[str, Any] = {}
        unavailable = []
        for name, expected in (("DeviceIdent", T.DeviceIdent), ("SerialNumber", T.StringVariable),
                               ("FirmwareVersion", T.StringVariable), ("SCdevicestate", T.UIntVariable),
                               ("ODoprh", T.UIntVariable), ("ODpwrc", T.UIntVariable),
                               ("LocationName", T.StringVariable)):
            try:
                values[name] = await device.ask(T.ReadRequest(name), expected, f"read {name}")
            except (DeviceError, LinkTimeout) as exc:
                log.info("%s: %s not read (%s); start-up goes on", self.name, name, exc)
                unavailable.append(name)
        ident = values.get("DeviceIdent")
        state = values.get("SCdevicestate")
        hours = values.get("ODoprh")
        power_ons = values.get("ODpwrc")
        location = values.get("LocationName")
        self.identity = DeviceIdentity(
            "LMS1xx", model=None if ident is None else ident.device,
            firmware=values["FirmwareVersion"].value.strip() if "FirmwareVersion" in values else None,
            serial=values["SerialNumber"].value.strip() if "SerialNumber" in values else None,
            state=None if state is None else T.DEVICE_STATES.get(state.value, f"state {state.value}"),
            operating_hours=None if hours is None else hours.value / 10,  # ODoprh counts tenths of an hour
            power_on_count=None if power_ons is None else power_ons.value,
            details=(() if ident is None else (("ident_version", ident.version),))
            + (() if location is None else (("location_name", location.value),)),
            unavailable=tuple(unavailable))
        if state is not None and state.value == 2:
            log.warning("%s: the device reports an error state (SCdevicestate 2)", self.name)

    async def _save_to_device(self, conn: Connection) -> SettingCheck:
        why = "the settings hold after a power cycle without this driver"
        try:
            reply = await self._request(conn, T.MethodCall("mEEwriteall"), T.MethodReply, "save to EEPROM")
        except DeviceError as exc:
            log.warning("%s: could not save the settings: %s", self.name, exc)
            return SettingCheck("saved settings", "mEEwriteall", "saved", None, None, "unsupported", why, str(exc))
        if not reply.ok:
            log.warning("%s: sAN mEEwriteall %d: the settings were not saved", self.name, reply.status)
            return SettingCheck("saved settings", "mEEwriteall", "saved", None, None, "unsupported", why,
                                f"sAN mEEwriteall {reply.status}")
        return SettingCheck("saved settings", "mEEwriteall", "saved", None, "saved", "changed", why)

    async def _start(self, conn: Connection) -> None:
        self.scan_config = await self._request(conn, T.ReadRequest("LMPscancfg"), T.ScanConfig, "read scan config")
        self.output_range = await self._request(conn, T.ReadRequest("LMPoutputRange"), T.OutputRange,
                                                "read output range")
        start = await self._request(conn, T.MethodCall("LMCstartmeas"), T.MethodReply, "start measurement")
        if not start.ok:
            raise DeviceError(f"start measurement: sAN LMCstartmeas {start.status}")
        run = await self._request(conn, T.MethodCall("Run"), T.MethodReply, "run")
        if not run.ok:
            raise DeviceError(f"run: sAN Run {run.status}")
        await self._wait_ready(conn)
        sub = await self._request(conn, T.EventRequest("LMDscandata", 1), T.EventReply, "subscribe to scans")
        if not sub.enabled:
            raise DeviceError("subscribe to scans: sEA LMDscandata 0")
        resolution = self.scan_config.sectors[0].resolution if self.scan_config.sectors else 0
        log.info("%s: configured: %.0f Hz, %.4f deg, output %s", self.name, self.scan_config.frequency / 100,
                 resolution / 10000, self.output_range.sectors if self.output_range else "?")

    def feed(self, data: bytes, recv_ns: int) -> None:
        if data:
            self._pump(data, recv_ns)
        while self._pending:
            message, stamp = self._pending.popleft()
            self._handle(message, stamp)

    async def shutdown(self, conn: Connection) -> None:
        await conn.send(T.encode_telegram(T.EventRequest("LMDscandata", 0), self.framing))

    # ---------------------------------------------------------------------------------------- details
    def _pump(self, data: bytes, recv_ns: int) -> None:
        """Feed bytes to the framer and queue every decoded message (bad telegrams are logged, skipped)."""
        self.framer.feed(data)
        messages: Iterator[tuple[Frame, T.Message]] = decoded_frames(self.framer, self._decode, self._bad_telegram)
        for _, message in messages:
            self._pending.append((message, recv_ns))

    def _decode(self, frame: Frame) -> T.Message:
        return T.decode_telegram(frame.payload, self.framing, min_range_m=self.min_range_m,
                                 max_range_m=self.max_range_m)

    def _bad_telegram(self, exc: ProtocolError, frame: Frame | None) -> None:
        """Count bad telegrams; log them at most once a second (a junk flood must not flood the log)."""
        self.decode_errors += 1
        now = self.clock.monotonic_ns()
        if now - self._last_warning_ns >= 1_000_000_000:
            extra = f" ({self._suppressed} more since the last report)" if self._suppressed else ""
            log.warning("%s: skipped a bad telegram: %s%s", self.name, exc, extra)
            self._last_warning_ns = now
            self._suppressed = 0
        else:
            self._suppressed += 1

    def _handle(self, message: T.Message, recv_ns: int) -> None:
        if isinstance(message, LmsScan):
            header = message.telegram.header
            start_s = self._start_time.seconds(header.time_since_startup_us)
            tx_s = self._tx_time.seconds(header.time_of_transmission_us)
            # The transmission time is closest to the arrival: fit on it, then map the sweep's own time.
            self.clock_mapper.observe(tx_s, recv_ns)
            self.deliver(message, recv_ns, self.clock_mapper.to_host_ns(start_s), start_s)
        elif isinstance(message, T.ErrorReply):
            self.device_error(f"sFA {message.code:X}: {message.description}")
        elif self.on_message is not None:
            self.on_message(message)

    async def _request(self, conn: Connection, request: T.Telegram, expected: type[Any], step: str,
                       resend_s: float | None = None) -> Any:
        """Send `request`, return the first reply of type `expected` with the same name; sFA -> DeviceError.

        With `resend_s` the request is sent again every `resend_s` until answered (only for requests that are
        safe to repeat), all within `request_timeout_s`.
        """
        name = request.telegram_name
        what = f"{step} ({request.command} {name})"
        return await conn.request(T.encode_telegram(request, self.framing),
                                  lambda: self._take_reply(expected, name, what), self._pump,
                                  self.request_timeout_s, what, resend_s)

    def _take_reply(self, expected: type[Any], name: str, what: str) -> Any:
        """The first queued reply of type `expected` named `name`, or None; other telegrams are passed on."""
        while self._pending:
            message, _ = self._pending.popleft()
            if isinstance(message, T.ErrorReply):
                raise DeviceError(f"{what}: sFA {message.code:X}, {message.description}")
            if isinstance(message, expected) and getattr(message, "telegram_name", name) == name:
                return message
            if isinstance(message, T.RawTelegram) and self.on_message is not None:
                self.on_message(message)  # unsolicited telegrams are passed on even during start-up
            else:
                log.debug("%s: ignoring %s during start-up", self.name, type(message).__name__)
        return None

    async def _wait_ready(self, conn: Connection) -> None:
        """Poll STlms until 7 (ready for measurement), for up to `ready_timeout_s`; a poll the busy device
        leaves unanswered is asked again while time remains."""
        deadline = self.clock.monotonic_ns() + int(self.ready_timeout_s * 1e9)
        while True:
            try:
                state: T.LmsState | None = await self._request(conn, T.ReadRequest("STlms"), T.LmsState,
                                                               "read device state")
            except LinkTimeout:
                if self.clock.monotonic_ns() > deadline:
                    raise
                state = None
            if state is not None and state.ready:
                if self.identity is not None:
                    self.identity = dataclasses.replace(
                        self.identity, details=(*self.identity.details, ("measurement_state",
                                                                         T.LMS_STATES[state.status])))
                return
            if self.clock.monotonic_ns() > deadline:
                status = "no answer" if state is None else \
                    f"STlms status {state.status} ({T.LMS_STATES.get(state.status, 'unlisted')})"
                raise DeviceError(f"device not ready after {self.ready_timeout_s:g} s: {status}")
            await self.clock.sleep(self.ready_poll_s)


class _Requests:
    """`Device` of `drivers.sick.lms.setup` on one connection (sFA -> DeviceError naming the step)."""

    def __init__(self, client: LmsClient, conn: Connection) -> None:
        self.client = client
        self.conn = conn

    async def ask(self, request: T.Telegram, expected: type[R], step: str) -> R:
        reply: R = await self.client._request(self.conn, request, expected, step)
        return reply
