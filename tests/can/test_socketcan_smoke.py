"""SocketCAN smoke test: two processes share a real vcan bus, and a kernel receive filter drops the rest.

python-can's `virtual` bus lives inside one process; this proves the vcan harness (tests/vm) gives separate
processes a real kernel bus, and that python-can's filters are installed in the kernel rather than silently
falling back to filtering in Python.
"""

from __future__ import annotations

import socket
import struct
import subprocess
import sys

import can
import pytest

pytestmark = pytest.mark.vcan

REQUEST_ID = 0x7DF
REPLY_ID = 0x7E8
STOP = 0xFF
ROUNDS = 5
# Generous: under software emulation a Python start-up that imports python-can takes seconds.
TIMEOUT_S = 60.0

# The other process: answers each request on REPLY_ID, each time after three frames our filter must drop.
RESPONDER = f"""
import sys
import can

with can.Bus(interface="socketcan", channel=sys.argv[1],
             can_filters=[{{"can_id": {REQUEST_ID}, "can_mask": 0x7FF, "extended": False}}]) as bus:
    print("ready", flush=True)
    while (request := bus.recv(timeout={TIMEOUT_S})) is not None and request.data[0] != {STOP}:
        bus.send(can.Message(arbitration_id=0x100, data=b"noise", is_extended_id=False))
        bus.send(can.Message(arbitration_id={REPLY_ID + 1}, data=request.data, is_extended_id=False))
        bus.send(can.Message(arbitration_id={REPLY_ID}, data=request.data, is_extended_id=True))
        bus.send(can.Message(arbitration_id={REPLY_ID}, data=bytes(reversed(request.data)),
                             is_extended_id=False))
    sys.exit(0 if request is not None else "responder: no request within the timeout")
"""


def _kernel_filters(bus: can.BusABC) -> list[tuple[int, int]]:
    """The (id, mask) pairs the kernel holds for this socket, read back with getsockopt."""
    raw = bus.socket.getsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, 64)  # type: ignore[attr-defined]
    values = struct.unpack(f"={len(raw) // 4}I", raw)
    return list(zip(values[::2], values[1::2]))


def test_two_processes_exchange_frames_through_a_kernel_filter(vcan_channel: str) -> None:
    reply_filter = [{"can_id": REPLY_ID, "can_mask": 0x7FF, "extended": False}]
    with can.Bus(interface="socketcan", channel=vcan_channel, can_filters=reply_filter) as filtered, \
            can.Bus(interface="socketcan", channel=vcan_channel) as monitor:
        assert _kernel_filters(filtered) == [(REPLY_ID, 0x7FF | socket.CAN_EFF_FLAG)]
        responder = subprocess.Popen([sys.executable, "-c", RESPONDER, vcan_channel],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert responder.stdout is not None
            assert responder.stdout.readline().strip() == "ready", responder.communicate(timeout=TIMEOUT_S)
            replies = []
            for counter in range(ROUNDS):
                filtered.send(can.Message(arbitration_id=REQUEST_ID, data=[0x02, 0x01, counter],
                                          is_extended_id=False))
                reply = filtered.recv(timeout=TIMEOUT_S)
                assert reply is not None, f"no reply to request {counter}"
                replies.append(reply)
            filtered.send(can.Message(arbitration_id=REQUEST_ID, data=[STOP], is_extended_id=False))
            _, errors = responder.communicate(timeout=TIMEOUT_S)
            assert responder.returncode == 0, errors
        finally:
            if responder.poll() is None:
                responder.kill()
                responder.wait()

        assert [(r.arbitration_id, r.is_extended_id, bytes(r.data)) for r in replies] == [
            (REPLY_ID, False, bytes([counter, 0x01, 0x02])) for counter in range(ROUNDS)]
        assert filtered.recv(timeout=0.5) is None, "a frame outside the filter got through"

        # The unfiltered socket proves the dropped frames really were on the bus.
        seen = []
        while (message := monitor.recv(timeout=0.5)) is not None:
            seen.append((message.arbitration_id, message.is_extended_id))
    expected = ([(REQUEST_ID, False), (0x100, False), (REPLY_ID + 1, False), (REPLY_ID, True), (REPLY_ID, False)]
                * ROUNDS + [(REQUEST_ID, False)])
    assert seen == expected


def test_a_frame_sent_on_vcan_keeps_its_fields(vcan_channel: str) -> None:
    """Id width, length, payload and the remote flag survive the kernel (one socket to another)."""
    frames = [
        can.Message(arbitration_id=0x236, data=bytes(range(8)), is_extended_id=False),
        can.Message(arbitration_id=0x18DAF110, data=b"\x03\x22\xf1\x90", is_extended_id=True),
        can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False),
        can.Message(arbitration_id=0x123, is_remote_frame=True, dlc=4, is_extended_id=False),
    ]
    with can.Bus(interface="socketcan", channel=vcan_channel) as sender, \
            can.Bus(interface="socketcan", channel=vcan_channel) as receiver:
        for frame in frames:
            sender.send(frame)
        received = [receiver.recv(timeout=TIMEOUT_S) for _ in frames]
    assert all(r is not None for r in received)
    assert [(r.arbitration_id, r.is_extended_id, r.is_remote_frame, r.dlc, bytes(r.data)) for r in received] == [
        (f.arbitration_id, f.is_extended_id, f.is_remote_frame, f.dlc, bytes(f.data)) for f in frames]
    assert all(r.channel == vcan_channel and r.timestamp > 0 for r in received)
