"""An LD-MRS emulator on the shared `DeviceEmulator` base: answers the commands as the device does and
streams scans at the configured rate (12.5 Hz by default) from a source.

    emu = LdmrsEmulator(SyntheticScans())        # or emulator_scans("ldmrs", "...hexlog"), or the simulator
    port = await emu.start()                     # 127.0.0.1, a free port (port=0)

Device behaviour:
- one device, shared by every connection: its parameters (`memory`, a `ParameterMemory`: what it has stored,
  `parameters={...}` at construction, survives a reconnect; `SaveConfig` keeps it over `power_cycle()`; the
  device's refusals: see `drivers.sick.ldmrs.device_parameters`), whether it measures, and its clock (seconds
  since the emulated power-on, `power_on_s` at start, running `drift_ppm` fast or slow; `SetNTPSeconds` /
  `SetNTPFraction` set it);
- `beam_tilt_rad` is its beam tilt (read-only parameter 0x3302); `unsupported={...}` parameters it lacks
  (older firmware, or an LD-MRS400001 without the S01 range parameters): GetParameter and SetParameter fail;
- it measures from power-on (`measuring=True`), as the device does; `StopMeasure` / `StartMeasure` switch it;
- replies echo the command id; an unknown command, an unknown parameter or an unsupported value gets the id
  with bit 15 set (failure); `Reset` has no reply: the device restarts (connections drop, its clock starts
  again from 0);
- each scan is restamped: scan number, sweep start/end from the device clock (the sweep takes 27.5 % of the
  period and ends 2 ms before the message is sent, as in the 2012 capture), mirror side alternating; scans
  and error/warning messages go out only when their data output flag (parameter 0x1012, active low) is on;
- the stored settings act on the scans as the device's would: points outside the start/end angle are left
  out, ignore near range (with range reduction 1) drops the points closer than 15 m, and a stored mounting yaw
  is added to every angle with processing flag 0x40 set and the mounting in the scan header.

Faults beyond the base's (drop, refuse, stall, garbage, truncate, delay): `fail_commands` (a set of command ids
answered with failure), `memory.refuse_writes` / `memory.ignore_writes` (parameters whose writes fail, or are
acknowledged and not kept), `send_message(message)` (e.g. an `LdmrsErrorWarning` with error bits, to every
client now), `warning_every_scan` (a warning message after every scan, as the 2012 capture shows).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Mapping

import numpy as np

from daemon.core.clock import Clock
from drivers.sick.drain import decoded_frames
from drivers.sick.emulator import DeviceEmulator, Session
from drivers.sick.errors import ProtocolError
from drivers.sick.ldmrs import codec as L
from drivers.sick.ldmrs.device_parameters import NEAR_RANGE_CM, ParameterMemory
from drivers.sick.ldmrs.scan import POINT_DTYPE, SCAN_HEADER
from drivers.sick.ldmrs.synthetic import SyntheticScans, restamp_scan_body
from drivers.sick.sources import ScanSource

log = logging.getLogger(__name__)


SWEEP_FRACTION = 0.275
"""Part of the period the sweep takes (0.022 s of 0.080 s in the capture)."""
SEND_DELAY_S = 0.002
"""Between the end of the sweep and the message's header time, in the capture."""


class LdmrsSession(Session):
    """One client's connection; the device state lives in the emulator."""

    def __init__(self, emulator: LdmrsEmulator) -> None:
        self.emu = emulator
        self.framer = L.LdmrsFramer()
        self.protocol_errors = 0

    @property
    def streaming(self) -> bool:  # type: ignore[override]  # read-only here: the device state decides
        return self.emu.measuring

    def receive(self, data: bytes) -> list[bytes]:
        self.framer.feed(data)
        replies: list[bytes] = []
        for _, command in decoded_frames(self.framer, self._decode, self._bad_message):
            reply = self.emu.answer(command)
            if reply is not None:
                replies.append(self.emu.frame(reply))
        return replies

    @staticmethod
    def _decode(frame: L.LdmrsFrame) -> L.LdmrsCommand | None:
        if frame.data_type != L.DATA_TYPE_COMMAND:
            log.debug("emulator: ignoring a %s message from the client", frame.type_name)
            return None
        return L.decode_command(frame.body)

    def _bad_message(self, exc: ProtocolError, frame: L.LdmrsFrame | None) -> None:
        self.protocol_errors += 1
        log.debug("emulator: bad message from the client: %s", exc)

    def next_stream_telegram(self) -> bytes | None:
        return self.emu.next_stream_bytes(self.due_ns)


class LdmrsEmulator(DeviceEmulator):
    """An LD-MRS on a TCP port; scans from `source` (scan bodies: synthetic, a capture, the simulator)."""

    name = "ldmrs-emulator"

    def __init__(self, source: ScanSource[bytes] | None = None, *, host: str = "127.0.0.1", port: int = 0,
                 clock: Clock | None = None, power_on_s: float = 100.0, drift_ppm: float = 0.0,
                 measuring: bool = True, device_id: int = 0, status: L.DeviceStatus | None = None,
                 parameters: Mapping[int, int] | None = None, unsupported: Iterable[int] = (),
                 beam_tilt_rad: float = 0.0, operating_minutes: int = 123_456) -> None:
        super().__init__(host, port, clock=clock)
        self.source: ScanSource[bytes] = source if source is not None else SyntheticScans()
        self._minutes_base = operating_minutes
        self.memory = ParameterMemory(parameters, unsupported, beam_tilt_rad, self._powered_minutes)
        self.measuring = measuring
        self.device_id = device_id
        self.drift_ppm = drift_ppm
        self.status = status or L.DeviceStatus(
            firmware_version=0x2810, fpga_version=0x1300, scanner_status=0x030B, temperature_raw=470,
            serial_year_week=0x0911, serial_counter=42, fpga_date=(0x2009, 0x0312, 0x1500),
            dsp_date=(0x2009, 0x0312, 0x1600))
        self.fail_commands: set[int] = set()
        """Command ids the emulated device answers with failure (bit 15), to exercise error paths."""
        self.warning_every_scan: L.LdmrsErrorWarning | None = None
        self.commands_received: list[L.LdmrsCommand] = []
        self._set_clock(power_on_s)
        self._scan_number = 0
        self._mirror_rear = False
        self.recorded_mirror_side = False
        """Keep each scan's own mirror side instead of alternating it: for scans replayed from a recording, whose
        elevations (with a tilted beam) were measured on the side the recording says."""

    @property
    def parameters(self) -> ParameterMemory:
        """The device's parameter values (`emulator.parameters[PARAM_...]`)."""
        return self.memory

    def _powered_minutes(self) -> int:
        return self._minutes_base + int((self.clock.monotonic_ns() - self._clock_ref_ns) // 60_000_000_000)

    # ------------------------------------------------------------------------------------------ clock
    def _set_clock(self, device_s: float) -> None:
        self._clock_ref_ns = self.clock.monotonic_ns()
        self._clock_ref_s = device_s

    def device_time_s(self) -> float:
        """The emulated device clock: seconds since power-on, or NTP seconds once set."""
        elapsed = (self.clock.monotonic_ns() - self._clock_ref_ns) / 1e9
        return self._clock_ref_s + elapsed * (1 + self.drift_ppm * 1e-6)

    def device_ntp(self) -> int:
        return L.seconds_to_ntp(min(max(self.device_time_s(), 0.0), 2.0**32 - 1))

    # ---------------------------------------------------------------------------------------- device
    @property
    def period_s(self) -> float:  # type: ignore[override]  # a property here: the configured rate
        return 1.0 / self.memory.frequency_hz

    def new_session(self) -> LdmrsSession:
        return LdmrsSession(self)

    def frame(self, message: L.LdmrsMessage) -> bytes:
        return L.encode_message(message, ntp=self.device_ntp(), device_id=self.device_id)

    def output_enabled(self, bit: int) -> bool:
        return not self.parameters[L.PARAM_DATA_OUTPUT_FLAGS] & bit  # active low

    def answer(self, command: L.LdmrsCommand) -> L.LdmrsReply | None:
        """The device's reply to one command (None: no reply, as for Reset)."""
        self.commands_received.append(command)
        del self.commands_received[:-100]
        cid = command.command_id if not isinstance(command, L.UnknownCommand) else command.raw_id
        if cid in self.fail_commands:
            return L.LdmrsReply(cid, failed=True)
        if isinstance(command, L.GetStatus):
            return L.status_reply(self.status)
        if isinstance(command, L.StartMeasure):
            self.measuring = True
        elif isinstance(command, L.StopMeasure):
            self.measuring = False
        elif isinstance(command, L.SetParameter):
            refusal = self.memory.set(command.parameter, command.value)
            if refusal is not None:
                log.debug("emulator: SetParameter %s = %d refused: %s", L.parameter_name(command.parameter),
                          command.value, refusal)
                return L.LdmrsReply(cid, failed=True)
        elif isinstance(command, L.GetParameter):
            if command.parameter not in self.memory:
                return L.LdmrsReply(cid, failed=True)
            return L.parameter_reply(command.parameter, self.memory.get(command.parameter))
        elif isinstance(command, L.SetNtpSeconds):
            self._set_clock(command.seconds + math.modf(self.device_time_s())[0])
        elif isinstance(command, L.SetNtpFraction):
            self._set_clock(math.floor(self.device_time_s()) + command.fraction / 2.0**32)
        elif isinstance(command, L.ResetDefaults):
            self.memory.factory_reset()
        elif isinstance(command, L.SaveConfig):
            self.memory.save()
        elif isinstance(command, L.Reset):
            self.power_cycle()
            return None
        else:
            return L.LdmrsReply(cid, failed=True)
        return L.LdmrsReply(cid)

    def power_cycle(self) -> None:
        """The device restarts: every connection drops, its clock starts from 0, it measures again with the
        parameters it had saved (what was only set is lost)."""
        self.drop_connections()
        self._set_clock(0.0)
        self.memory.power_cycle()
        self.measuring = True

    def send_message(self, message: L.LdmrsMessage) -> None:
        """Write one message to every client now (e.g. an error message)."""
        self.send_garbage(self.frame(message))

    def next_stream_bytes(self, due_ns: int) -> bytes | None:
        """The scan due at `due_ns` (and the per-scan warning, if set), framed, or None (nothing this period)."""
        out = b""
        if self.output_enabled(L.OUTPUT_SCAN):
            body = self.source.next_scan(due_ns)
            if body is None:
                return None
            now = self.device_time_s()
            end = max(0.0, now - SEND_DELAY_S)
            start = max(0.0, end - SWEEP_FRACTION * self.period_s)
            self._scan_number = (self._scan_number + 1) & 0xFFFF
            if self.recorded_mirror_side and len(body) >= SCAN_HEADER.size:
                self._mirror_rear = bool(SCAN_HEADER.unpack_from(body)[15] & L.SCAN_FLAG_MIRROR_REAR)
            else:
                self._mirror_rear = not self._mirror_rear
            body = restamp_scan_body(self._apply_settings(body), scan_number=self._scan_number,
                                     start_ntp=L.seconds_to_ntp(start), end_ntp=L.seconds_to_ntp(end),
                                     mirror_rear=self._mirror_rear)
            out += L.LdmrsFrame(L.DATA_TYPE_SCAN, body, device_id=self.device_id, ntp=self.device_ntp()).encode()
        if self.warning_every_scan is not None and self.output_enabled(L.OUTPUT_ERRORS):
            out += self.frame(self.warning_every_scan)
        return out or None

    def _apply_settings(self, body: bytes) -> bytes:
        """What the stored settings do to a scan: field of view, ignore near range, stored mounting yaw."""
        if len(body) < SCAN_HEADER.size:
            return body
        fields = list(SCAN_HEADER.unpack_from(body))
        records = np.frombuffer(body, dtype=POINT_DTYPE, offset=SCAN_HEADER.size, count=fields[8]).copy()
        start, end = self.memory.field_ticks()
        keep = (records["angle_ticks"] <= start) & (records["angle_ticks"] >= end)
        if self.memory.near_range_dropped():
            keep &= records["distance_cm"] > NEAR_RANGE_CM
        records = records[keep]
        yaw = self.memory.mounting_yaw_ticks()
        if yaw:  # the device adds its stored yaw to every angle and says so
            records["angle_ticks"] = (records["angle_ticks"].astype(np.int32) + yaw).astype(np.int16)
            fields[15] |= L.SCAN_FLAG_HORIZONTAL_OFFSET
        fields[6], fields[7], fields[8] = start, end, len(records)
        fields[9:15] = [L.int16_value(self.memory.values.get(p, 0)) for p in
                        (L.PARAM_MOUNTING_YAW, L.PARAM_MOUNTING_PITCH, L.PARAM_MOUNTING_ROLL, L.PARAM_MOUNTING_X,
                         L.PARAM_MOUNTING_Y, L.PARAM_MOUNTING_Z)]
        return SCAN_HEADER.pack(*fields) + records.tobytes()
