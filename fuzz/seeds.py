"""Seeds for the fuzz targets: the real captures in ../shared/data where present, and what the emulators send.

The emulators are driven sans-IO here (a session fed the real clients' start-up requests, no socket), so the
seeds are exactly the bytes a client sees on the loopback link; the real captures add what real devices send.
Every function returns a list of byte strings, each at most `limit` bytes.
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

from fuzz.oracles import ROOT

if TYPE_CHECKING:
    import can

SHARED = ROOT.parent / "shared" / "data"


def shared(name: str) -> Path | None:
    path = SHARED / name
    return path if path.is_file() else None


def bounded(items: Iterable[bytes], limit: int) -> list[bytes]:
    return [item[:limit] for item in items if item]


# ------------------------------------------------------------------------------------------------ LD-MRS
def ldmrs_frames(real: bool = True) -> list[bytes]:
    """Whole LD-MRS messages: the real log's (scans and error/warning messages) unless `real` is False, then the
    emulator's answers to the real client's start-up commands and its streamed scans."""
    from drivers.sick.ldmrs import codec as L
    from drivers.sick.ldmrs.emulator import LdmrsEmulator

    frames: list[bytes] = []
    path = shared("sick/ldmrs_20120921-200352.hexlog") if real else None
    if path is not None:
        lines = [bytes.fromhex(line) for line in path.read_text().split()]
        frames += lines[:3] + [line for line in lines if line[14:16] == b"\x20\x30"][:3]
    emulator = LdmrsEmulator()
    session = emulator.new_session()
    for command in (L.GetStatus(), L.StopMeasure(), L.SetParameter(L.PARAM_DATA_OUTPUT_FLAGS, 0xFFEE),
                    L.SetParameter(L.PARAM_SCAN_FREQUENCY, 3200), L.GetParameter(L.PARAM_SCAN_FREQUENCY),
                    L.StartMeasure(), L.SetNtpSeconds(5), L.GetParameter(0x7777)):
        frames += session.receive(L.encode_message(command))
        frames.append(L.encode_message(command))
    emulator.warning_every_scan = L.LdmrsErrorWarning(0, 0, 0x0008, 0)
    framer = L.LdmrsFramer()
    for _ in range(2):
        framer.feed(emulator.next_stream_bytes(emulator.clock.monotonic_ns()) or b"")
        frames += [f.encode() for f in framer.frames_available()]  # a scan, then the warning sent with it
    car = L.LdmrsObject(object_id=4, age=12, prediction_age=0, relative_time_ms=20, reference=(5.5, -1.25),
                        reference_sigma=(0.1, 0.2), closest=(5.0, -1.0), bounding_box_center=(5.6, -1.2),
                        bounding_box_size=(1.8, 4.2), box_center=(5.6, -1.2), box_size=(1.8, 4.2),
                        box_orientation_raw=-32, absolute_velocity=(3.0, 0.5), absolute_velocity_sigma=(0.3, 0.3),
                        relative_velocity=(-2.0, 0.0), classification=5, classification_age=10,
                        classification_certainty=80, contour=((5.0, -1.0), (5.1, -2.0)))
    frames.append(L.encode_message(L.LdmrsObjects(L.seconds_to_ntp(123.5), (car,))))
    return frames


def ldmrs_streams(limit: int) -> list[bytes]:
    frames = ldmrs_frames()
    small = [f for f in frames if len(f) < 200]
    return bounded([*frames, b"".join(small), b"junk" + b"".join(small[:3])], limit)


# --------------------------------------------------------------------------------------------- LMS1xx CoLa
def cola_payloads(framing: str, real: bool = True) -> list[bytes]:
    """CoLa telegram payloads: real ones (the LMS111 session, the LMS1xx CoLa-A scan) unless `real` is False, the
    real client's start-up requests and the emulator's answers to them, and the emulator's streamed scans."""
    from drivers.sick.capture import read_capture_chunks
    from drivers.sick.lms import telegrams as T
    from drivers.sick.lms.emulator import LmsEmulator
    from drivers.sick.lms.framing import make_framer
    from drivers.sick.lms.geometry import FULL_START_ANGLE, FULL_STOP_ANGLE

    payloads: list[bytes] = []
    capture = shared("sick/lms111_colab_20210302.json") if real else None
    if capture is not None and framing == "cola-b":
        framer = make_framer("cola-b")
        for _, chunk in read_capture_chunks(capture, "wireshark-json"):
            framer.feed(chunk)
            while (frame := framer.next_frame()) is not None and len(payloads) < 16:
                payloads.append(frame.payload)
    text = shared("sick/lms1xx_colaa_ssn.txt") if real else None
    if text is not None and framing == "cola-a":
        payloads.append(text.read_bytes().strip())
    emulator = LmsEmulator(framing=framing, warmup_s=0.0)  # type: ignore[arg-type]
    session = emulator.new_session()
    full = T.Sector(5000, FULL_START_ANGLE, FULL_STOP_ANGLE)
    requests = [T.SetAccessMode(3, 0xF4724744), T.ReadRequest("LMPscancfg"), T.SetScanConfig(5000, (full,)),
                T.SetOutputRange((full,)), T.ReadRequest("LMPoutputRange"),
                T.SetDataConfig(channel=1, remission=1, time=1, output_interval=1), T.ReadRequest("LMDscandatacfg"),
                T.MethodCall("LMCstartmeas"), T.MethodCall("Run"), T.EventRequest("LMDscandata", 1),
                T.ReadRequest("STlms"), T.ReadRequest("DeviceIdent"), T.ReadRequest("LMDscandata"),
                T.RawTelegram("nothing", "sRN", b"")]
    framer = make_framer(framing)  # type: ignore[arg-type]
    for request in requests:
        wire = T.encode_telegram(request, framing)  # type: ignore[arg-type]
        framer.feed(wire + b"".join(session.receive(wire)))
    streamed = session.next_stream_telegram()
    framer.feed(streamed or b"")
    while (frame := framer.next_frame()) is not None:
        payloads.append(frame.payload)
    return payloads


def cola_streams(framing: str, limit: int) -> list[bytes]:
    from drivers.sick.lms.framing import frame

    wires = [frame(p, framing) for p in cola_payloads(framing)]  # type: ignore[arg-type]
    small = [w for w in wires if len(w) < 300]
    return bounded([*wires, b"".join(small), b"\x00junk" + b"".join(small[:4])], limit)


# --------------------------------------------------------------------------------------------------- CAN
def can_messages(count: int = 400) -> list[can.Message]:
    """Frames of the real parked capture (or the ECU emulator's broadcast when it is absent)."""
    from drivers.obd2.logs import read_log

    path = shared("can/imiev_parked_candump.log")
    if path is not None:
        return [msg for msg, _ in zip(read_log(path), range(count))]
    return emulated_can_messages(count)


def emulated_can_messages(count: int) -> list[can.Message]:
    import can

    from drivers.obd2.broadcast import BroadcastEncoder
    from drivers.obd2.dbc import load_dbc

    db = load_dbc(None)
    encoder = BroadcastEncoder(db)
    ids = [m.frame_id for m in db.messages]
    out = []
    for i in range(count):
        frame_id = ids[i % len(ids)]
        out.append(can.Message(timestamp=1000.0 + i * 0.01, arbitration_id=frame_id, is_extended_id=False,
                               data=encoder.encode(frame_id, {}, counter=i % 16), channel="can0"))
    return out


def can_logs(suffix: str, limit: int) -> list[bytes]:
    """A short log of the real (or emulated) bus in the format of `suffix`, written by python-can."""
    from drivers.obd2.logs import write_log

    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for count in (5, 60, 400):
            path = Path(tmp) / f"seed{count}{suffix}"
            write_log(path, can_messages(count))
            out.append(path.read_bytes())
    return bounded(out, limit)


# ---------------------------------------------------------------------------------------- configuration
def configs(limit: int) -> list[bytes]:
    texts = [(ROOT / "config" / name).read_bytes() for name in ("atlascar2.yaml", "loopback.yaml")]
    texts.append(b"planner:\n  hypotheses:\n    steering_angles_deg: [0, 3, -3]\n  length: {policy: fixed}\n"
                 b"defaults: &d {x: 1.0}\nsensors:\n  lms_left: {kind: lms1xx, host: 127.0.0.1, mounting: *d}\n")
    return bounded(texts, limit)


def scenes(limit: int) -> list[bytes]:
    texts = [path.read_bytes() for path in sorted((ROOT / "docs" / "examples").glob("*.json"))]
    texts.append(json.dumps({"obstacles": [[5.0, 0.5], [6.0, -1.0]], "speed_mps": 3.0,
                             "route": {"previous": [0.0, 0.0], "next": [20.0, 2.0]},
                             "lane_lines": [[[0.0, 1.75], [30.0, 1.75]]]}).encode())
    return bounded(texts, limit)


def wireshark_json(limit: int) -> list[bytes]:
    """A few packets of the real CoLa-B session's export (or a made-up one of the same shape)."""
    capture = shared("sick/lms111_colab_20210302.json")
    if capture is not None:
        packets = json.loads(capture.read_text())[:6]
    else:
        from drivers.sick.lms.framing import frame

        payload = frame(cola_payloads("cola-b")[0], "cola-b")
        packets = [{"_source": {"layers": {"tcp": {"tcp.payload": payload.hex(":"),
                                                   "Timestamps": {"tcp.time_relative": "0.25"}}}}}]
    return bounded([json.dumps(packets).encode(), json.dumps(packets[:2], indent=1).encode()], limit)
