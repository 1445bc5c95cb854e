"""The transmit guard: only allowed OBD-II requests and flow control reach the bus, at a bounded rate."""

from __future__ import annotations

from collections.abc import Callable

import can
import pytest

from drivers.obd2.errors import ListenOnlyError, RateLimitExceeded, TransmitRefused
from drivers.obd2.guard import GuardedBus, TransmitPolicy


def frame(arbitration_id: int, hex_data: str, **kwargs: object) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=bytes.fromhex(hex_data),
                       is_extended_id=bool(kwargs.pop("is_extended_id", False)), **kwargs)  # type: ignore[arg-type]


ALLOWED = [
    frame(0x7DF, "02010D0000000000"),            # functional speed request
    frame(0x7E0, "0201000000000000"),            # physical supported-PIDs request
    frame(0x7E7, "07010D0C05040F110000"[:16]),   # six PIDs at once
    frame(0x7E0, "3000000000000000"),            # flow control: clear to send
    frame(0x7E3, "3100000000000000"),            # flow control: wait
]
REFUSED = [
    frame(0x236, "1011100040000060"),            # a broadcast frame: never ours to send
    frame(0x7DF, "0104000000000000"),            # service 04: clear diagnostic codes
    frame(0x7E0, "0211010000000000"),            # service 11: ECU reset
    frame(0x7E0, "022E000000000000"),            # service 2E: write data
    frame(0x7DF, "02010D00", dlc=4),             # not padded
    frame(0x7DF, "02010D0000000000", is_extended_id=True),
    frame(0x7DF, "3000000000000000"),            # flow control on the functional id
    frame(0x7E8, "03410D0000000000"),            # an ECU's answer id
    frame(0x7DF, "0001000000000000"),            # PCI length 0
    frame(0x7DF, "0801010101010101"),            # PCI length beyond a single frame
    frame(0x7E0, "1008410000000000"),            # a first frame: we never send multi-frame requests
    frame(0x7E0, "2100000000000000"),            # a consecutive frame
    frame(0x7E0, "3300000000000000"),            # flow status 3 does not exist
    can.Message(arbitration_id=0x7DF, is_remote_frame=True, dlc=8, is_extended_id=False),
]


@pytest.mark.parametrize("msg", ALLOWED, ids=lambda m: f"{m.arbitration_id:03X}#{bytes(m.data).hex()}")
def test_allowed_frames(msg: can.Message) -> None:
    assert TransmitPolicy().classify(msg) in ("request", "flow_control")


@pytest.mark.parametrize("msg", REFUSED, ids=lambda m: f"{m.arbitration_id:03X}#{bytes(m.data).hex()}")
def test_every_other_frame_is_refused(msg: can.Message) -> None:
    with pytest.raises(TransmitRefused):
        TransmitPolicy().classify(msg)


def test_a_refused_frame_never_reaches_the_bus(new_channel: Callable[[], str]) -> None:
    channel = new_channel()
    with can.Bus(interface="virtual", channel=channel) as inner, can.Bus(interface="virtual", channel=channel) as spy:
        guarded = GuardedBus(inner, TransmitPolicy())
        with pytest.raises(TransmitRefused, match="allow-list"):
            guarded.send(REFUSED[0])
        with pytest.raises(TransmitRefused, match="periodic"):
            guarded.send_periodic(ALLOWED[0], 0.01)
        guarded.send(ALLOWED[0])
        received = spy.recv(timeout=1.0)
        assert received is not None and received.arbitration_id == 0x7DF
        assert spy.recv(timeout=0.1) is None
        assert guarded.refused == {"TransmitRefused": 2} and guarded.sent == {"request": 1, "flow_control": 0}
        assert not any(name.endswith("bus") and not name.startswith("_GuardedBus") for name in vars(guarded))
        guarded.release()


def test_requests_are_rate_limited_but_flow_control_is_not(new_channel: Callable[[], str]) -> None:
    now = [0.0]
    with can.Bus(interface="virtual", channel=new_channel()) as inner:
        guarded = GuardedBus(inner, TransmitPolicy(max_request_rate_hz=10.0, burst=2), now=lambda: now[0])
        guarded.send(ALLOWED[0])
        guarded.send(ALLOWED[0])
        with pytest.raises(RateLimitExceeded, match="10/s"):
            guarded.send(ALLOWED[0])
        for _ in range(20):
            guarded.send(ALLOWED[3])
        now[0] += 0.1
        guarded.send(ALLOWED[0])
        with pytest.raises(RateLimitExceeded):
            guarded.send(ALLOWED[0])
        guarded.release()


def test_listen_only_sends_nothing_at_all() -> None:
    policy = TransmitPolicy(listen_only=True)
    for msg in ALLOWED + REFUSED:
        with pytest.raises(ListenOnlyError):
            policy.classify(msg)


def test_a_guarded_bus_cannot_be_wrapped_twice(new_channel: Callable[[], str]) -> None:
    with can.Bus(interface="virtual", channel=new_channel()) as inner:
        guarded = GuardedBus(inner, TransmitPolicy())
        with pytest.raises(TypeError):
            GuardedBus(guarded, TransmitPolicy())
        guarded.release()


def test_wrapping_keeps_the_receive_filters_of_the_bus(new_channel: Callable[[], str]) -> None:
    filters = [{"can_id": 0x236, "can_mask": 0x7FF, "extended": False}]
    with can.Bus(interface="virtual", channel=new_channel(), can_filters=filters) as inner:
        guarded = GuardedBus(inner, TransmitPolicy())
        assert inner.filters == filters and guarded.filters == filters
        guarded.set_filters([{"can_id": 0x7E8, "can_mask": 0x7F8, "extended": False}])
        assert inner.filters == [{"can_id": 0x7E8, "can_mask": 0x7F8, "extended": False}]
        guarded.release()
