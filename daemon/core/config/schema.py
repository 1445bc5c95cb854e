"""The configuration schema: typed, immutable objects with every default stated here.

One attribute docstring per field is its documentation: `docs/configuration.md` is generated from it
(`python -m daemon.core.config.docgen`), and a test keeps the two in step. Conventions (`docs/conventions.md`):
metres, seconds, radians inside the code; YAML keys ending in `_deg` take degrees; the vehicle frame has its
origin on the ground under the centre of the rear axle, x ahead, y left, z up; angles are positive
counter-clockwise; steering is positive to the left, and every steering field says whether it is the
steering-wheel or the road-wheel angle.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, SerializerFunctionWrapHandler, model_serializer, model_validator

from daemon.core.config.types import (
    Bearing,
    ConfigPath,
    Host,
    Port,
    Radians,
    RoadWheelAngle,
    Section,
    ZenohEndpoint,
    degrees,
)
from daemon.core.lidars import (
    LDMRS_DARK_RANGE_M,
    LDMRS_END_ANGLE_DEG,
    LDMRS_FIELD_OF_VIEW_DEG,
    LDMRS_SCAN_FREQUENCIES_HZ,
    LDMRS_START_ANGLE_DEG,
    LMS_ANGLE_RANGE_DEG,
    LMS_DARK_RANGE_M,
    LMS_FIELD_OF_VIEW_DEG,
    LMS_MAX_RANGE_M,
    LMS_MEAN_FILTER_SCANS,
    MIN_RANGE_M,
    ldmrs_scan_setup_problems,
)

# Derived sizes a valid configuration may reach (docs/limits.md): each check says which setting exceeds it.
MAX_HYPOTHESES = 1001
"""Hypotheses per cycle (the thesis tries 27; a 0.078-degree step over +-39 degrees reaches this)."""
MAX_PLANNER_NODES = 100_000
"""Hypotheses times nodes per cycle."""
MAX_GRID_CELLS = 4_000_000
"""Cells of the occupancy grid (2,000 x 2,000; the thesis's grid has 500 x 500)."""
MIN_AZIMUTH_BIN_DEG = 0.01
"""Narrowest azimuth bin (36,000 bins)."""
MAX_LIST_ITEMS = 64
"""Entries of a configured list or map (sensors, PIDs, endpoints, lengths beyond the hypotheses)."""


# ----------------------------------------------------------------------------------------------- sensors
class Mounting(Section):
    """A sensor's pose in the vehicle frame: translation, then yaw-pitch-roll (intrinsic Z-Y-X)."""

    x: float = Field(0.0, ge=-10.0, le=10.0)
    """Sensor origin ahead of the rear axle, m."""
    y: float = Field(0.0, ge=-5.0, le=5.0)
    """Sensor origin to the left of the car's centre line, m."""
    z: float = Field(0.0, ge=-1.0, le=5.0)
    """Sensor origin above the ground, m."""
    yaw: Radians = degrees(0.0, alias="yaw_deg", ge=-180.0, le=180.0)
    """Rotation about z (counter-clockwise seen from above, 0 = looking ahead), degrees."""
    pitch: Radians = degrees(0.0, alias="pitch_deg", ge=-90.0, le=90.0)
    """Rotation about the yawed y axis (positive tilts the sensor's x axis down), degrees."""
    roll: Radians = degrees(0.0, alias="roll_deg", ge=-180.0, le=180.0)
    """Rotation about the yawed and pitched x axis, degrees."""


_SCAN_RATES_HZ = {"lms1xx": (25.0, 50.0), "ldmrs": LDMRS_SCAN_FREQUENCIES_HZ}


class FlexResSector(Section):
    """One LD-MRS FlexRes sector: from its start angle down to the next sector's (the last one to the end angle)."""

    start: Radians = Field(alias="start_deg", ge=LDMRS_END_ANGLE_DEG[0], le=LDMRS_START_ANGLE_DEG[1])
    """Where the sector starts, degrees (sensor frame, 0 ahead, positive left); starts strictly decrease."""
    resolution: Radians = Field(alias="resolution_deg", gt=0.0, le=1.0)
    """Angular step in the sector, degrees: 0.125, 0.25, 0.5 or 1."""


class LdmrsSettings(Section):
    """What the driver writes to an LD-MRS on every connect (kind `ldmrs` only). docs/ldmrs.md has the table."""

    start_angle: Radians = degrees(50.0, alias="start_angle_deg", ge=LDMRS_START_ANGLE_DEG[0],
                                   le=LDMRS_START_ANGLE_DEG[1])
    """Scan start angle, degrees (0 ahead, positive left; the scan runs down to the end angle)."""
    end_angle: Radians = degrees(-60.0, alias="end_angle_deg", ge=LDMRS_END_ANGLE_DEG[0], le=LDMRS_END_ANGLE_DEG[1])
    """Scan end angle, degrees; below the start angle."""
    resolution: Literal["constant", "focused", "flexres"] = "constant"
    """Angular resolution type: `constant` (one step over the field, any scan rate), `focused` (finer ahead) or
    `flexres` (the sectors below); focused and flexres run at 12.5 Hz only."""
    flexres_sectors: tuple[FlexResSector, ...] = ()
    """FlexRes sectors (with `resolution: flexres` only): 1 to 8, at most 440 shots per scan, at most 20 deg at
    0.125 deg."""
    sensitivity_control: bool = False
    """Let the device lower its sensitivity (down to 60 %) in direct sun light. Off: full sensitivity, so that
    dark obstacles are seen as far as the device can."""
    objects: bool = False
    """Also stream the device's object lists (the planner does not use them)."""
    set_device_time: bool = False
    """Set the device clock (NTP seconds and fraction) to this computer's on connect. Off by default: the
    device may serve other clients that rely on its clock; scans are mapped to host time either way."""
    save_to_device: bool = False
    """Store the settings written in the device's permanent memory (SaveConfig). Off by default: they are
    written on every connect anyway, and its flash memory wears."""

    def problems(self, scan_frequency_hz: float | None) -> list[str]:
        """Why the device cannot run these settings at this scan rate (empty: it can)."""
        sectors = tuple((math.degrees(s.start), round(math.degrees(s.resolution), 6)) for s in self.flexres_sectors)
        return ldmrs_scan_setup_problems(scan_frequency_hz, math.degrees(self.start_angle),
                                         math.degrees(self.end_angle), self.resolution, sectors)


class LmsSettings(Section):
    """What the driver writes to an LMS1xx on every connect (kind `lms1xx` only). docs/sick.md has the table."""

    start_angle: Radians = degrees(-135.0, alias="start_angle_deg", ge=LMS_ANGLE_RANGE_DEG[0],
                                   le=LMS_ANGLE_RANGE_DEG[1])
    """First angle of the output range, degrees (sensor frame: 0 ahead, counter-clockwise)."""
    end_angle: Radians = degrees(135.0, alias="end_angle_deg", ge=LMS_ANGLE_RANGE_DEG[0], le=LMS_ANGLE_RANGE_DEG[1])
    """Last angle of the output range, degrees; above the start angle."""
    rssi: bool = False
    """Stream the remission (RSSI, 8-bit) channel with the ranges."""
    mean_filter_scans: int = Field(0, ge=0, le=LMS_MEAN_FILTER_SCANS[1])
    """Average this many scans in the device (2 to 100; 0 = off). Off by default: it adds that many scans of
    latency and smears moving obstacles."""
    particle_filter: bool = False
    """The device's particle filter (drops single echoes from rain, snow, dust). Off by default."""
    fog_filter: bool = False
    """The device's fog filter (glitch suppression set to fog mode). Off by default."""
    ready_timeout_s: float = Field(45.0, gt=0.0, le=600.0)
    """How long to wait for the device to report ready after the start (a scan-configuration change takes
    about 30 s), s."""
    save_to_device: bool = False
    """Store the settings written in the device's EEPROM (mEEwriteall). Off by default: they are written on
    every connect anyway, and EEPROM wears."""

    @model_validator(mode="after")
    def _consistent(self) -> LmsSettings:
        if self.end_angle <= self.start_angle:
            raise ValueError(f"end_angle_deg ({math.degrees(self.end_angle):g}) must be above start_angle_deg "
                             f"({math.degrees(self.start_angle):g})")
        if self.mean_filter_scans == 1:
            raise ValueError("mean_filter_scans 1: the mean filter averages 2 to 100 scans (0 = off)")
        return self


class Sensor(Section):
    """One lidar on the car's Ethernet."""

    kind: Literal["lms1xx", "ldmrs"]
    """Device family: `lms1xx` (SICK LMS151/LMS111) or `ldmrs` (SICK LD-MRS)."""
    host: Host
    """The device's IP address or host name."""
    port: Port | None = None
    """TCP port; empty = the protocol's default (CoLa-A 2111, CoLa-B 2112, LD-MRS 12002)."""
    protocol: Literal["cola-a", "cola-b", "ldmrs"] | None = None
    """Wire protocol; empty = `cola-b` for `lms1xx`, `ldmrs` for `ldmrs`."""
    enabled: bool = True
    """A disabled sensor is neither connected nor expected."""
    mounting: Mounting = Mounting()
    """Where the sensor sits on the car (vehicle frame)."""
    min_range_m: float = Field(MIN_RANGE_M, ge=0.0, le=10.0)
    """Ranges below this are not trusted (window, dirt, rain) and marked invalid, m."""
    max_range_m: float = Field(LMS_MAX_RANGE_M, gt=0.0, le=400.0)
    """Ranges beyond this are marked invalid, m (LMS151 50 m, LD-MRS 300 m)."""
    connect_timeout_s: float = Field(2.0, gt=0.0, le=60.0)
    """Give up one connection attempt after this long, s."""
    silence_timeout_s: float = Field(0.5, gt=0.0, le=60.0)
    """No telegram for this long means the link is dead (half-open socket): reconnect, s."""
    scan_frequency_hz: float | None = Field(None, gt=0.0, le=100.0)
    """Scan rate to configure; empty = keep the device's setting (LMS151 50 Hz at 0.5 deg, LD-MRS 12.5 Hz;
    12.5 Hz for an LD-MRS with the focused or flexres resolution)."""
    ldmrs: LdmrsSettings = LdmrsSettings()
    """LD-MRS settings (kind `ldmrs` only)."""
    lms: LmsSettings = LmsSettings()
    """LMS1xx settings (kind `lms1xx` only)."""
    field_of_view: tuple[Bearing, Bearing] | None = Field(None, alias="field_of_view_deg")
    """[right, left] edges of what the sensor sees, sensor frame, degrees; empty = the device's (LMS1xx
    -135..135, LD-MRS -50..50). Narrow it where the car's body masks the view: coverage in degraded mode."""
    no_echo_free_m: float | None = Field(None, gt=0.0, le=400.0)
    """In degraded mode a beam without an echo counts as free up to this range, m; empty = the rated range on
    dark (10 % remission) targets: LMS151 18 m, LD-MRS 50 m."""
    stop_on_exit: bool = True
    """On shutdown, end the streaming the daemon started: an LMS1xx is unsubscribed from scans, an LD-MRS told
    to stop measuring (which stops it for every client connected to it)."""

    @model_validator(mode="after")
    def _protocol_matches_kind(self) -> Sensor:
        allowed = {"lms1xx": ("cola-a", "cola-b"), "ldmrs": ("ldmrs",)}[self.kind]
        if self.protocol is not None and self.protocol not in allowed:
            raise ValueError(f"protocol {self.protocol!r} does not fit kind {self.kind!r}: expected one of "
                             + ", ".join(repr(p) for p in allowed))
        if self.field_of_view is not None and self.field_of_view[0] >= self.field_of_view[1]:
            raise ValueError("field_of_view_deg: expected [right, left] with right < left")
        rates = _SCAN_RATES_HZ[self.kind]
        if self.scan_frequency_hz is not None and self.scan_frequency_hz not in rates:
            raise ValueError(f"scan_frequency_hz {self.scan_frequency_hz} is not a rate a {self.kind} device "
                             f"supports: expected one of {', '.join(str(r) for r in rates)}")
        other = "lms" if self.kind == "ldmrs" else "ldmrs"
        if other in self.model_fields_set:
            raise ValueError(f"`{other}` settings apply to kind {'lms1xx' if other == 'lms' else 'ldmrs'} only; "
                             f"this sensor is kind {self.kind} (use `{'ldmrs' if other == 'lms' else 'lms'}`)")
        if self.kind == "ldmrs":
            problems = self.ldmrs.problems(self.scan_frequency_hz)
            if problems:
                raise ValueError("an LD-MRS cannot run these settings (scan_frequency_hz, ldmrs): "
                                 + "; ".join(problems))
        return self

    @model_serializer(mode="wrap")
    def _without_the_other_kinds_settings(self, handler: SerializerFunctionWrapHandler) -> Any:
        data = handler(self)
        if isinstance(data, dict):
            data.pop("lms" if self.kind == "ldmrs" else "ldmrs", None)
        return data

    @property
    def effective_protocol(self) -> str:
        return self.protocol or ("cola-b" if self.kind == "lms1xx" else "ldmrs")

    @property
    def effective_port(self) -> int:
        return self.port or {"cola-a": 2111, "cola-b": 2112, "ldmrs": 12002}[self.effective_protocol]

    @property
    def effective_field_of_view(self) -> tuple[float, float]:
        """(right, left) edges, sensor frame, rad."""
        if self.field_of_view is not None:
            return self.field_of_view
        low, high = LMS_FIELD_OF_VIEW_DEG if self.kind == "lms1xx" else LDMRS_FIELD_OF_VIEW_DEG
        return math.radians(low), math.radians(high)

    @property
    def effective_no_echo_free_m(self) -> float:
        rated = LMS_DARK_RANGE_M if self.kind == "lms1xx" else LDMRS_DARK_RANGE_M
        return min(self.max_range_m, self.no_echo_free_m if self.no_echo_free_m is not None else rated)


# ------------------------------------------------------------------------------------------------ CAN bus
class Obd(Section):
    """OBD-II (ISO 15765-4) polling."""

    enabled: bool = True
    """Probe service 01 at start and poll the PIDs below; broadcast frames are used either way."""
    poll_hz: float = Field(10.0, gt=0.0, le=50.0)
    """Requests per second for each polled PID."""
    timeout_s: float = Field(0.1, gt=0.0, le=5.0)
    """An answer later than this is a timeout (real ECUs answer within tens of ms), s."""
    response_pending_timeout_s: float = Field(5.0, gt=0.0, le=30.0)
    """How long to wait after a 0x78 'response pending' negative response, s."""
    multi_frame_timeout_s: float = Field(1.0, gt=0.0, le=30.0)
    """ISO 15765-2 N_Cr: each frame of a multi-frame answer must follow the previous one within this, s."""
    pids: tuple[str, ...] = Field(("vehicle_speed",), max_length=MAX_LIST_ITEMS)
    """Standard service-01 PIDs to poll, by name (see `atlascar2 can-dump --list-pids`)."""
    probe_retry_s: float = Field(10.0, gt=0.0, le=600.0)
    """While no ECU answers the service-01 probe, probe again after this long, s."""
    max_requests_per_s: float = Field(20.0, gt=0.0, le=100.0)
    """Transmit guard: OBD-II requests beyond this rate are refused (bursts of up to 4 allowed)."""


class Can(Section):
    """The car's CAN bus through python-can."""

    interface: str = "socketcan"
    """python-can interface name: `socketcan` on the car, `virtual` in tests, `socketcand` to reach a bus served
    by another process (the ECU emulator, the replayer), `pcan`, `kvaser`, `slcan`, ..."""
    channel: str = "can0"
    """python-can channel (`can0`, `vcan0`, `PCAN_USBBUS1`, ...); for `socketcand`, the bus name the server serves."""
    host: Host | None = None
    """`socketcand` only, and required there: the server's IPv4 address (`127.0.0.1` for the emulator)."""
    port: Port | None = None
    """`socketcand` only: the server's TCP port; empty = socketcand's default, 29536."""
    bitrate: int | None = Field(None, ge=10_000, le=1_000_000)
    """Bit rate for adapters that set it themselves; empty for SocketCAN, where the OS sets it (500 kbit/s)."""
    dbc: ConfigPath = Path("imiev.dbc")
    """DBC file of the broadcast signals, relative to this configuration file."""
    listen_only: bool = False
    """Send nothing at all on the bus (no OBD-II requests, no ISO-TP flow control)."""
    obd: Obd = Obd()
    """OBD-II polling."""

    @model_validator(mode="after")
    def _no_multicast(self) -> Can:
        if "multicast" in self.interface.lower():
            raise ValueError("multicast CAN interfaces are not allowed: use `socketcan` or `virtual`")
        return self

    @model_validator(mode="after")
    def _socketcand_address(self) -> Can:
        if self.interface != "socketcand":
            if self.host is not None or self.port is not None:
                raise ValueError(f"host and port are for interface 'socketcand' only, not {self.interface!r}")
        elif self.host is None:
            raise ValueError("host is required with interface 'socketcand': the server's address, e.g. 127.0.0.1 "
                             "(there is no discovery)")
        elif ":" in self.host:
            raise ValueError(f"host {self.host!r}: python-can's socketcand client speaks IPv4 only")
        return self

    @property
    def effective_port(self) -> int:
        return self.port or 29536


# ------------------------------------------------------------------------------------------------ vehicle
class Vehicle(Section):
    """The car's geometry and steering (Mitsubishi i-MiEV)."""

    wheelbase_m: float = Field(2.55, gt=0.5, le=10.0)
    """Distance from the rear axle to the front axle, m."""
    length_m: float = Field(3.595, gt=0.5, le=20.0)
    """Footprint length, bumper to bumper, m."""
    width_m: float = Field(1.775, gt=0.3, le=5.0)
    """Footprint width, m."""
    rear_overhang_m: float = Field(0.425, ge=0.0, le=5.0)
    """How far the footprint reaches behind the rear axle, m (the front reaches `length_m - rear_overhang_m`)."""
    max_road_wheel_angle: Radians = degrees(41.5, alias="max_road_wheel_angle_deg", gt=0.0, lt=89.0)
    """Largest road-wheel steering angle either way, degrees."""
    steering_ratio: float = Field(15.0, gt=1.0, le=40.0)
    """Steering-wheel angle divided by road-wheel angle. Uncalibrated default: see docs/calibration.md."""
    steering_wheel_offset: Radians = degrees(0.0, alias="steering_wheel_offset_deg", ge=-90.0, le=90.0)
    """Steering-wheel reading when the road wheels point straight ahead, degrees."""

    @model_validator(mode="after")
    def _overhang_inside_length(self) -> Vehicle:
        if self.rear_overhang_m >= self.length_m:
            raise ValueError(f"rear_overhang_m ({self.rear_overhang_m}) must be less than length_m ({self.length_m})")
        return self

    @property
    def front_overhang_m(self) -> float:
        """Distance from the rear axle to the front bumper, m."""
        return self.length_m - self.rear_overhang_m

    def road_wheel_from_steering_wheel(self, steering_wheel_rad: float) -> float:
        return (steering_wheel_rad - self.steering_wheel_offset) / self.steering_ratio


# ------------------------------------------------------------------------------------------------ planner
class Hypotheses(Section):
    """The set of constant-steering arcs tried every cycle."""

    steering_step: Radians = degrees(3.0, alias="steering_step_deg", gt=0.0, le=45.0)
    """Road-wheel angle between neighbouring hypotheses, degrees (thesis: 3)."""
    steering_max: Radians = degrees(39.0, alias="steering_max_deg", ge=0.0, lt=89.0)
    """Largest road-wheel angle tried either way, degrees (thesis: 39, giving 27 hypotheses)."""
    steering_angles: tuple[RoadWheelAngle, ...] | None = Field(None, alias="steering_angles_deg",
                                                               max_length=MAX_HYPOTHESES)
    """Explicit road-wheel angles in degrees, in priority order; overrides step and max when given."""
    nodes: int = Field(10, ge=1, le=200)
    """Nodes evenly spaced along each arc, the first at length/nodes (thesis: 10)."""

    @model_validator(mode="after")
    def _bounded_count(self) -> Hypotheses:
        count = self.count()
        if count > MAX_HYPOTHESES:
            if self.steering_angles is not None:
                raise ValueError(f"steering_angles_deg lists {count} angles, more than the {MAX_HYPOTHESES} "
                                 "hypotheses the planner takes")
            least = 2 * math.degrees(self.steering_max) / (MAX_HYPOTHESES - 1)
            raise ValueError(
                f"steering_step_deg {math.degrees(self.steering_step):g} with steering_max_deg "
                f"{math.degrees(self.steering_max):g} gives {count:,} hypotheses, more than the {MAX_HYPOTHESES:,} "
                f"the planner takes: make steering_step_deg at least {least:.3g}")
        if count * self.nodes > MAX_PLANNER_NODES:
            raise ValueError(f"{count} hypotheses of {self.nodes} nodes are {count * self.nodes:,} nodes, more than "
                             f"the {MAX_PLANNER_NODES:,} planned in one cycle: fewer nodes or hypotheses")
        return self

    def count(self) -> int:
        """How many hypotheses `angles()` gives, without making them."""
        if self.steering_angles is not None:
            return len(self.steering_angles)
        return 2 * math.floor(self.steering_max / self.steering_step + 1e-9) + 1

    def angles(self) -> tuple[float, ...]:
        """Road-wheel angles (rad) in the thesis's order: straight, +step, -step, +2 step, ... (ties to the first)."""
        if self.steering_angles is not None:
            return self.steering_angles
        count = math.floor(self.steering_max / self.steering_step + 1e-9)
        result = [0.0]
        for k in range(1, count + 1):
            result += [k * self.steering_step, -k * self.steering_step]
        return tuple(result)


class Length(Section):
    """How long each hypothesis is."""

    policy: Literal["fixed", "speed", "per_hypothesis"] = "speed"
    """`fixed`: `fixed_m` (not clamped); `speed`: v^2/(2 mu g) clamped to [min_m, max_m]; `per_hypothesis`: the list."""
    fixed_m: float = Field(12.96, gt=0.0, le=200.0)
    """Length for the `fixed` policy, m (the thesis's tests: 3.24 and 12.96)."""
    friction_mu: float = Field(0.393, gt=0.0, le=2.0)
    """Tyre-road friction for the stopping distance v^2/(2 mu g) (the thesis's code: 0.393)."""
    min_m: float = Field(4.5, gt=0.0, le=200.0)
    """Shortest speed-dependent length, m (thesis: 4.5, the minimum that allows a turn-around)."""
    max_m: float = Field(20.0, gt=0.0, le=200.0)
    """Longest speed-dependent length, m (thesis: 20)."""
    per_hypothesis_m: tuple[float, ...] = Field((), max_length=MAX_HYPOTHESES)
    """Lengths, one per hypothesis in order, for the `per_hypothesis` policy, m."""

    @model_validator(mode="after")
    def _consistent(self) -> Length:
        if self.min_m > self.max_m:
            raise ValueError(f"min_m ({self.min_m}) must not exceed max_m ({self.max_m})")
        if self.policy == "per_hypothesis" and not self.per_hypothesis_m:
            raise ValueError("policy 'per_hypothesis' needs per_hypothesis_m: one length per hypothesis")
        if any(not 0.0 < value <= 200.0 for value in self.per_hypothesis_m):
            raise ValueError("per_hypothesis_m: every length must be in (0, 200] m")
        return self


class Weights(Section):
    """The score weights of P = (m1 DAP + m2 ADAP + m3 DLO) CL FS."""

    dap: float = Field(0.10, ge=0.0, le=1.0)
    """m1: weight of the distance to the attractor point (thesis: 0.10)."""
    adap: float = Field(0.00, ge=0.0, le=1.0)
    """m2: weight of the angle to the attractor point (thesis: 0.00)."""
    dlo: float = Field(0.90, ge=0.0, le=1.0)
    """m3: weight of the distance to the nearest obstacle (thesis: 0.90)."""


class SpeedAdvice(Section):
    """Advised speed from the steering angle: linear from straight to full lock."""

    straight_mps: float = Field(10.0, ge=0.0, le=40.0)
    """Advised speed when going straight, m/s (thesis: 10)."""
    full_lock_mps: float = Field(1.0, ge=0.0, le=40.0)
    """Advised speed at the maximum road-wheel angle, m/s (thesis: 1)."""


class Attractor(Section):
    """The point the planner is drawn to."""

    mode: Literal["fixed", "route"] = "fixed"
    """`fixed`: the point below, in the vehicle frame; `route`: from previous/next route waypoints."""
    x_m: float = Field(6.0, ge=-100.0, le=500.0)
    """Fixed attractor x (ahead), m (thesis's simulation: 6)."""
    y_m: float = Field(0.0, ge=-500.0, le=500.0)
    """Fixed attractor y (left), m."""
    heading: Radians = degrees(0.0, alias="heading_deg", ge=-180.0, le=180.0)
    """Fixed attractor heading (the direction to arrive in; ADAP compares the nearest node's with it), degrees."""
    route_lookahead_m: float = Field(12.0, gt=0.0, le=200.0)
    """In `route` mode, the attractor is this far ahead on the line through the waypoints, m (thesis: 12)."""


class Planner(Section):
    """The multi-hypothesis arc planner."""

    collision_mode: Literal["swept", "thesis"] = "swept"
    """`swept`: the exact swept footprint along each arc; `thesis`: footprints at the discrete nodes."""
    hypotheses: Hypotheses = Hypotheses()
    """Which arcs are tried."""
    length: Length = Length()
    """How long they are."""
    weights: Weights = Weights()
    """Score weights."""
    lane_crossing_factor: float = Field(0.40, ge=0.0, le=1.0)
    """CL: factor on the score of a left-turning arc whose footprint covers a lane line (thesis's code 0.40)."""
    dap_norm_m: float = Field(8.0, gt=0.0, le=100.0)
    """DAPnorm = max(0, 1 - DAP / dap_norm_m), m (thesis: 8)."""
    dlo_norm_m: float = Field(10.0, gt=0.0, le=100.0)
    """DLO starts at, and is normalised by, this distance, m (thesis: 10)."""
    smoothing_samples: int = Field(5, ge=1, le=50)
    """Published steering is the mean of the last N chosen angles (thesis: 5; 1 = off)."""
    speed_advice: SpeedAdvice = SpeedAdvice()
    """Advised speed."""
    attractor: Attractor = Attractor()
    """Attractor point."""
    jit_cache_dir: ConfigPath | None = None
    """Where numba caches compiled code; empty = $ATLASCAR2_CACHE_DIR/numba, then ~/.cache/atlascar2/numba."""


# ------------------------------------------------------------------------------------------------- fusion
class Grid(Section):
    """The occupancy grid around the car."""

    cell_m: float = Field(0.2, gt=0.01, le=5.0)
    """Cell size, m (thesis: 0.2)."""
    half_extent_m: float = Field(50.0, gt=1.0, le=500.0)
    """The grid covers +-this distance around the rear axle in x and y, m (thesis: 50)."""

    @model_validator(mode="after")
    def _bounded_cells(self) -> Grid:
        side = math.ceil(2.0 * self.half_extent_m / self.cell_m - 1e-9)
        if side * side > MAX_GRID_CELLS:
            least = 2.0 * self.half_extent_m / math.isqrt(MAX_GRID_CELLS)
            raise ValueError(f"cell_m {self.cell_m:g} over half_extent_m {self.half_extent_m:g} gives "
                             f"{side:,} x {side:,} cells, more than the {MAX_GRID_CELLS:,} of a grid: make cell_m "
                             f"at least {least:.3g} or half_extent_m smaller")
        return self


class Fusion(Section):
    """From three scans to one 2D obstacle cloud in the vehicle frame."""

    azimuth_bin: Radians = degrees(0.6, alias="azimuth_bin_deg", ge=0.0, le=10.0)
    """Keep the nearest point per azimuth bin, degrees (thesis: 0.6; 0 = keep every point; else at least 0.01)."""
    self_margin_m: float = Field(0.05, ge=0.0, le=1.0)
    """Points within the footprint grown by this margin are the car itself and dropped, m."""
    ldmrs_drop_flags: tuple[Literal["transparent", "clutter", "ground", "dirt"], ...] = (
        "transparent", "clutter", "ground", "dirt")
    """LD-MRS point flags that remove a point."""
    min_height_m: float = Field(0.15, ge=-1.0, le=3.0)
    """3D points lower than this above the ground are ground, not obstacles, m."""
    max_height_m: float = Field(2.5, gt=0.0, le=10.0)
    """3D points higher than this pass over the car, m."""
    grid: Grid = Grid()
    """Occupancy grid."""

    @model_validator(mode="after")
    def _bounded_bins(self) -> Fusion:
        if 0.0 < self.azimuth_bin < math.radians(MIN_AZIMUTH_BIN_DEG):
            raise ValueError(f"azimuth_bin_deg {math.degrees(self.azimuth_bin):g} gives more than "
                             f"{round(360 / MIN_AZIMUTH_BIN_DEG):,} bins: 0 (keep every point) or at least "
                             f"{MIN_AZIMUTH_BIN_DEG}")
        return self


# ---------------------------------------------------------------------------------------------- freshness
class Freshness(Section):
    """How old an input may be and still be acted on."""

    lidar_s: float = Field(0.15, gt=0.0, le=5.0)
    """A scan older than this at planning time is left out, s (LMS151 scans every 20 ms, LD-MRS every 80 ms)."""
    speed_s: float = Field(0.25, gt=0.0, le=5.0)
    """Vehicle speed older than this is not used, s (broadcast every 20 ms)."""
    steering_s: float = Field(0.1, gt=0.0, le=5.0)
    """Steering-wheel angle older than this is not used, s (broadcast every 10 ms)."""
    gear_s: float = Field(0.5, gt=0.0, le=10.0)
    """Gear older than this is not used, s."""


# -------------------------------------------------------------------------------------------------- zenoh
class Zenoh(Section):
    """Where decisions and warnings are published (docs/zenoh-api.md)."""

    mode: Literal["peer", "client", "router"] = "peer"
    """Zenoh session mode: `peer` (a dashboard connects straight to the daemon) or `client` (through a router)."""
    connect: tuple[ZenohEndpoint, ...] = Field((), max_length=MAX_LIST_ITEMS)
    """Endpoints to connect to, e.g. `tcp/127.0.0.1:7447` (a router in `client` mode)."""
    listen: tuple[ZenohEndpoint, ...] = Field(("tcp/127.0.0.1:7447",), max_length=MAX_LIST_ITEMS)
    """Endpoints to listen on. Loopback only by default; opening it to the car's network: docs/zenoh-api.md
    (TLS and access control)."""
    multicast_scouting: bool = False
    """Multicast discovery. Off by default: endpoints are explicit."""
    key_prefix: str = Field("atlascar2", pattern=r"^[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*$")
    """Every key expression starts with this (`atlascar2/decision`, `atlascar2/warnings`, ...)."""
    config_file: ConfigPath | None = None
    """A Zenoh JSON5 configuration loaded first (TLS certificates, access control); the keys above override
    its mode, endpoints and scouting."""


# ---------------------------------------------------------------------------------------------- coverage
class Coverage(Section):
    """What counts as seen when a lidar is stale (degraded mode)."""

    boundary_spacing_m: float = Field(0.2, gt=0.01, le=1.0)
    """The edge of the fresh sensors' coverage is handed to the planner as points this far apart, m (less than
    the footprint's width, so no arc slips through)."""
    path_ahead_m: float = Field(5.0, gt=0.5, le=50.0)
    """Length of the zone ahead of the front bumper, as wide as the car, that fresh lidars must cover, m."""
    path_ahead_fraction: float = Field(0.9, gt=0.0, le=1.0)
    """Least share of that zone the fresh sensors must see for a decision; below it: no decision."""


# --------------------------------------------------------------------------------------------- warnings
class Assist(Section):
    """Driver-assist warnings (docs/daemon.md)."""

    caution_ttc_s: float = Field(2.5, gt=0.0, le=20.0)
    """Forward collision: caution when the time to collision along the current arc is at most this, s."""
    warning_ttc_s: float = Field(1.6, gt=0.0, le=20.0)
    """Forward collision: warning at or below this time to collision, s."""
    reaction_time_s: float = Field(1.0, ge=0.0, le=5.0)
    """Driver reaction time in the stopping distance v t + v^2 / (2 a), s."""
    braking_mps2: float = Field(6.0, gt=0.5, le=12.0)
    """Braking deceleration in the stopping distance, m/s^2; critical when the obstacle is closer than that."""
    min_speed_mps: float = Field(0.3, ge=0.0, le=10.0)
    """No forward-collision warning below this speed (standing or creeping), m/s."""
    steer_advice_ratio: float = Field(0.5, gt=0.0, le=1.0)
    """Steer advice when the current arc is blocked, or scores below this fraction of the chosen arc's."""
    steer_advice_min_deg: float = Field(3.0, ge=0.0, le=45.0)
    """...and the chosen road-wheel angle differs from the current one by at least this, degrees."""
    lane_lines: tuple[tuple[tuple[float, float], ...], ...] = ()
    """Centre or lane lines as polylines [[x, y], ...] in the vehicle frame, m: the planner's CL term and the
    centre-line crossing warning; empty = no lane lines, no such warning."""
    lane_crossing_s: float = Field(1.0, gt=0.0, le=10.0)
    """Warn when the current arc's footprint crosses a lane line within this time, s."""
    raise_after_cycles: int = Field(3, ge=1, le=100)
    """A warning is raised after its condition held this many consecutive cycles."""
    clear_after_cycles: int = Field(5, ge=1, le=1000)
    """...and cleared after it was absent this many consecutive cycles."""
    repeat_s: float = Field(1.0, gt=0.0, le=60.0)
    """Active warnings are published again this often (and on every change), s."""

    @model_validator(mode="after")
    def _ordered(self) -> Assist:
        if self.warning_ttc_s > self.caution_ttc_s:
            raise ValueError(f"warning_ttc_s ({self.warning_ttc_s}) must not exceed caution_ttc_s "
                             f"({self.caution_ttc_s})")
        if any(len(line) < 2 for line in self.lane_lines):
            raise ValueError("lane_lines: every line needs at least two [x, y] points")
        return self


# ----------------------------------------------------------------------------------------------- service
class Service(Section):
    """The daemon process: when it plans, what it publishes how often, how it reports to systemd."""

    trigger: str | None = None
    """Sensor whose every scan starts a planning cycle (each cycle uses the newest scan of every sensor);
    empty = the first enabled `lms1xx` (50 Hz), else the first enabled sensor."""
    fallback_cycle_s: float = Field(0.1, gt=0.0, le=5.0)
    """While the trigger sensor is silent, a cycle still runs this long after the previous one (degraded or
    no decision, and the warning why), s."""
    dashboard_hz: float = Field(5.0, gt=0.0, le=50.0)
    """Rate of the dashboard messages (hypotheses, obstacles, free space, occupancy grid), Hz."""
    health_hz: float = Field(1.0, gt=0.0, le=50.0)
    """Rate of the health and vehicle-state messages (health also on every change), Hz."""
    ready_timeout_s: float = Field(15.0, gt=0.0, le=600.0)
    """systemd READY=1 once every sensor streams and the speed is known, or after this long with a degraded
    status, s."""
    stall_limit_s: float = Field(0.5, gt=0.0, le=60.0)
    """The systemd watchdog is fed only while a cycle completed within this, s."""


class Logging(Section):
    """Diagnostics on stderr (journald under systemd)."""

    level: Literal["DEBUG", "INFO", "WARNING", "ERROR"] = "INFO"
    """Least severe level written."""
    format: Literal["text", "json"] = "text"
    """`text`: one line per record; `json`: one JSON object per line."""


# --------------------------------------------------------------------------------------------------- root
class AppConfig(Section):
    """The whole configuration file."""

    sensors: dict[str, Sensor] = Field(default_factory=dict, max_length=MAX_LIST_ITEMS)
    """Lidars by name (`lms_left`, `lms_right`, `ldmrs`)."""
    can: Can = Can()
    """The car's CAN bus."""
    vehicle: Vehicle = Vehicle()
    """Geometry and steering."""
    planner: Planner = Planner()
    """The arc planner."""
    fusion: Fusion = Fusion()
    """Scan fusion, free space and grid."""
    freshness: Freshness = Freshness()
    """Freshness limits."""
    zenoh: Zenoh = Zenoh()
    """Publishing."""
    coverage: Coverage = Coverage()
    """Coverage in degraded mode."""
    assist: Assist = Assist()
    """Driver-assist warnings."""
    daemon: Service = Service()
    """The daemon process (`atlascar2 run`)."""
    logging: Logging = Logging()
    """Logging."""

    @model_validator(mode="before")
    @classmethod
    def _paths_resolve_when_absent(cls, data: object) -> object:
        # A section left out is validated as an empty one, so that its default paths (can.dbc) are relative to
        # the file too, as with `can: {}`, and the effective configuration printed loads again the same.
        if isinstance(data, dict) and "can" not in data:
            return {**data, "can": {}}
        return data

    @model_validator(mode="after")
    def _sensor_names(self) -> AppConfig:
        for name in self.sensors:
            if not name.replace("_", "").isalnum():
                raise ValueError(f"sensor name {name!r} must be letters, digits and underscores")
        trigger = self.daemon.trigger
        if trigger is not None and not (trigger in self.sensors and self.sensors[trigger].enabled):
            raise ValueError(f"daemon.trigger {trigger!r} is not an enabled sensor: expected one of "
                             + ", ".join(repr(n) for n, s in self.sensors.items() if s.enabled))
        return self

    @property
    def enabled_sensors(self) -> tuple[str, ...]:
        return tuple(name for name, sensor in self.sensors.items() if sensor.enabled)

    @property
    def trigger_sensor(self) -> str | None:
        """The sensor whose scans start cycles (`daemon.trigger`, else the first enabled LMS1xx)."""
        if self.daemon.trigger is not None:
            return self.daemon.trigger
        enabled = self.enabled_sensors
        return next((n for n in enabled if self.sensors[n].kind == "lms1xx"), enabled[0] if enabled else None)
