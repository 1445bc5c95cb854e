"""The server side of one socketcand connection, without sockets: states, answers, refusals, bad bytes."""

from __future__ import annotations

from drivers.obd2.socketcand.messages import CanFrame
from drivers.obd2.socketcand.session import (
    Close,
    Rejected,
    Reply,
    ServerSession,
    SessionState,
    StartStreaming,
    Transmit,
)


def _raw_session() -> ServerSession:
    session = ServerSession({"can0"})
    session.receive_data(b"< open can0 >")
    session.receive_data(b"< rawmode >")
    return session


def test_the_handshake_python_can_makes() -> None:
    session = ServerSession({"can0"})
    assert session.greeting() == b"< hi >" and session.state is SessionState.NO_BUS
    assert session.receive_data(b"< open can0 >") == [Reply(b"< ok >")]
    assert session.state is SessionState.BCM and session.bus == "can0"
    assert session.receive_data(b"< rawmode >") == [Reply(b"< ok >"), StartStreaming()]
    assert session.state is SessionState.RAW
    assert session.receive_data(b"< rawmode >") == [Reply(b"< ok >")]  # already streaming


def test_sends_become_frames_for_the_bus_in_bcm_and_raw_mode() -> None:
    session = ServerSession({"can0"})
    session.receive_data(b"< open can0 >")
    assert session.receive_data(b"< send 7DF 8 2 1 d 0 0 0 0 0 >") == [
        Transmit(CanFrame(0x7DF, bytes.fromhex("02010D0000000000")))]
    session.receive_data(b"< rawmode >")
    actions = session.receive_data(b"< send 7E0 8 30 0 0 0 0 0 0 0 >< echo >< sendrtr 123 2 >")
    assert actions == [Transmit(CanFrame(0x7E0, bytes.fromhex("3000000000000000"))), Reply(b"< echo >"),
                       Transmit(CanFrame(0x123, remote_length=2))]
    assert session.transmitted == 3


def test_a_bus_that_is_not_served_is_refused_and_the_connection_closed() -> None:
    session = ServerSession({"can0"})
    actions = session.receive_data(b"< open vcan7 >< rawmode >")
    assert actions[0] == Reply(b"< error could not open bus >")
    assert isinstance(actions[1], Close) and "vcan7" in actions[1].reason and "can0" in actions[1].reason
    assert len(actions) == 2 and session.state is SessionState.CLOSED
    assert session.receive_data(b"< open can0 >") == []


def test_nothing_but_open_before_a_bus_is_open() -> None:
    session = ServerSession({"can0"})
    assert session.receive_data(b"< send 123 0 >") == [Reply(b"< error open a bus first >")]
    assert session.receive_data(b"< echo >") == [Reply(b"< echo >")]
    assert session.state is SessionState.NO_BUS


def test_modes_and_commands_this_server_does_not_serve_are_refused_in_words() -> None:
    session = ServerSession({"can0"})
    session.receive_data(b"< open can0 >")
    assert session.receive_data(b"< subscribe 0 0 123 >") == [
        Reply(b"< error subscribe is not supported by this server (rawmode only) >")]
    assert session.receive_data(b"< bcmmode >") == [Reply(b"< ok >")]  # already there
    assert session.receive_data(b"< isotpmode >") == [
        Reply(b"< error isotpmode is not supported by this server (rawmode only) >")]
    session.receive_data(b"< rawmode >")
    assert session.receive_data(b"< bcmmode >") == [
        Reply(b"< error bcmmode is not supported by this server (rawmode only) >")]
    assert session.receive_data(b"< open can0 >") == [Reply(b"< error unknown command >")]
    assert session.receive_data(b"< statistics 1000 >") == [Reply(b"< error unknown command >")]
    assert session.state is SessionState.RAW


def test_bad_bytes_are_rejected_without_an_answer_and_the_session_goes_on() -> None:
    session = _raw_session()
    actions = session.receive_data(b"noise< send 7DF 9 1 >< send 7DF 1 5 >")
    assert [type(a) for a in actions] == [Rejected, Rejected, Transmit]
    assert "garbage" in str(actions[0].error) and "at most 8 bytes" in str(actions[1].error)  # type: ignore[union-attr]
    assert session.rejected == 2 and session.state is SessionState.RAW


def test_a_command_split_over_reads_waits_for_its_end() -> None:
    session = _raw_session()
    assert session.receive_data(b"< send 7DF 8 2 1 ") == []
    assert session.receive_data(b"d 0 0 0 0 0 >") == [Transmit(CanFrame(0x7DF, bytes.fromhex("02010D0000000000")))]
