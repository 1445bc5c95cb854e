"""The LD-MRS emulator's device behaviour, without sockets: command answers, clock, stamping, output flags."""

from __future__ import annotations

import pytest

from daemon.core.clock import ManualClock
from drivers.sick.ldmrs import codec as L
from drivers.sick.ldmrs.emulator import LdmrsEmulator, LdmrsSession
from drivers.sick.ldmrs.synthetic import SyntheticScans


def replies(session: LdmrsSession, *commands: L.LdmrsCommand) -> list[L.LdmrsMessage]:
    wire = b"".join(L.encode_message(c) for c in commands)
    out = []
    for chunk in session.receive(wire[:7]) + session.receive(wire[7:]):  # split mid-frame on purpose
        framer = L.LdmrsFramer()
        framer.feed(chunk)
        out += [L.decode_message(f) for f in framer.frames_available()]
    return out


def stream(emulator: LdmrsEmulator) -> list[tuple[L.LdmrsFrame, L.LdmrsMessage]]:
    data = emulator.next_stream_bytes(emulator.clock.monotonic_ns())
    return [] if data is None else L.decode_stream(data)[0]


def test_commands_are_answered_as_the_device_does() -> None:
    emulator = LdmrsEmulator(SyntheticScans(), clock=ManualClock())
    session = emulator.new_session()
    status, ok, freq, bad_freq, unknown_param, stop = replies(
        session, L.GetStatus(), L.SetParameter(L.PARAM_SCAN_FREQUENCY, 6400), L.GetParameter(L.PARAM_SCAN_FREQUENCY),
        L.SetParameter(L.PARAM_SCAN_FREQUENCY, 1000), L.GetParameter(0x7777), L.StopMeasure())
    assert status.status == emulator.status and not status.failed
    assert not ok.failed and ok.command_id == L.CMD_SET_PARAMETER
    assert (freq.parameter, freq.value) == (L.PARAM_SCAN_FREQUENCY, 6400) and emulator.period_s == 0.04
    assert bad_freq.failed and unknown_param.failed
    assert not stop.failed and not session.streaming
    (unknown,) = replies(session, L.UnknownCommand(raw_id=0x0077))
    assert unknown.failed and unknown.command_id == 0x0077
    emulator.fail_commands.add(L.CMD_START_MEASURE)
    (refused,) = replies(session, L.StartMeasure())
    assert refused.failed and not emulator.measuring


def test_scans_are_stamped_from_the_device_clock() -> None:
    clock = ManualClock(start_ns=10**9)
    emulator = LdmrsEmulator(SyntheticScans(), clock=clock, power_on_s=50.0, drift_ppm=100.0)
    clock.advance(1.0)
    (frame, first), = stream(emulator)
    assert isinstance(first, L.LdmrsScan) and first.point_count == 740
    device_now = 50.0 + 1.0 * (1 + 100e-6)
    assert frame.time_s == pytest.approx(device_now, abs=1e-6)
    assert first.end_s == pytest.approx(device_now - 0.002, abs=1e-6)
    assert first.end_s - first.start_s == pytest.approx(0.022, abs=1e-6)
    clock.advance(0.08)
    (_, second), = stream(emulator)
    assert second.scan_number == first.scan_number + 1 and second.mirror_rear != first.mirror_rear
    assert second.start_s - first.start_s == pytest.approx(0.08 * (1 + 100e-6), abs=1e-6)


def test_set_ntp_and_reset_move_the_device_clock() -> None:
    clock = ManualClock()
    emulator = LdmrsEmulator(SyntheticScans(), clock=clock, power_on_s=5.25)
    session = emulator.new_session()
    replies(session, L.SetNtpSeconds(3_900_000_000), L.SetNtpFraction(1 << 31))
    assert emulator.device_time_s() == pytest.approx(3_900_000_000.5, abs=1e-5)
    assert replies(session, L.Reset()) == []  # no reply: the device restarts
    assert emulator.device_time_s() == 0.0 and emulator.measuring


def test_output_flags_switch_scans_and_errors() -> None:
    clock = ManualClock()
    emulator = LdmrsEmulator(SyntheticScans(), clock=clock)
    emulator.warning_every_scan = L.LdmrsErrorWarning(0, 0, 0, 2)
    clock.advance(1.0)
    assert [type(m).__name__ for _, m in stream(emulator)] == ["LdmrsScan", "LdmrsErrorWarning"]
    session = emulator.new_session()
    replies(session, L.SetParameter(L.PARAM_DATA_OUTPUT_FLAGS, L.data_output_flags(scans=True, errors=False)))
    assert [type(m).__name__ for _, m in stream(emulator)] == ["LdmrsScan"]
    (every_output_off,) = replies(session, L.SetParameter(L.PARAM_DATA_OUTPUT_FLAGS, 0xFFFF))
    assert every_output_off.failed  # the manual: 0xFFFF is invalid
    replies(session, L.SetParameter(L.PARAM_DATA_OUTPUT_FLAGS,
                                    L.data_output_flags(scans=False, objects=True, errors=False)))
    assert emulator.next_stream_bytes(emulator.clock.monotonic_ns()) is None


def test_a_finite_source_ends_the_stream() -> None:
    emulator = LdmrsEmulator(SyntheticScans(count=1), clock=ManualClock(start_ns=10**9))
    assert len(stream(emulator)) == 1
    assert emulator.next_stream_bytes(emulator.clock.monotonic_ns()) is None


class _Bodies:
    """A scan source handing out given bodies in turn (as a HIL replay's recorded scans)."""

    def __init__(self, bodies: list[bytes]) -> None:
        self.bodies = list(bodies)

    def next_scan(self, due_ns: int) -> bytes | None:
        return self.bodies.pop(0) if self.bodies else None


@pytest.mark.parametrize("recorded", [False, True])
def test_the_mirror_side_alternates_unless_the_scans_carry_their_recorded_one(recorded: bool) -> None:
    import numpy as np

    from drivers.sick.ldmrs.scan import make_scan_body

    sides = [True, True, False, True, False, False]  # as a recording may hold them after a hold of odd length
    bodies = [make_scan_body(scan_number=i, layer=np.array([0]), angle_ticks=np.array([0]),
                             distance_cm=np.array([1000]), scan_flags=L.SCAN_FLAG_MIRROR_REAR if rear else 0)
              for i, rear in enumerate(sides)]
    emulator = LdmrsEmulator(_Bodies(bodies), clock=ManualClock())  # type: ignore[arg-type]  # a test source
    emulator.recorded_mirror_side = recorded
    sent = []
    for _ in sides:
        (scan,) = [m for f, m in stream(emulator) if f.data_type == L.DATA_TYPE_SCAN]
        sent.append(bool(scan.scan_flags & L.SCAN_FLAG_MIRROR_REAR))
    assert sent == (sides if recorded else [i % 2 == 0 for i in range(len(sides))])
