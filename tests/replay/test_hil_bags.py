"""A ROS 1 and a ROS 2 bag written here with rosbags (LaserScan from two LMS drivers, PointCloud2 from the
LD-MRS driver, can_msgs/Frame with the i-MiEV's broadcast frames) import and replay HIL: the daemon's own
drivers receive the scans re-encoded as the devices' telegrams (CoLa-B LMDscandata, LD-MRS 0x2202) from the
emulators, its CAN driver the frames, and it decides on all three lidars at the bag's speed."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from livedrive import daemon_on_replay, private_config
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from daemon.core.clock import NS_PER_S
from daemon.recording.importers import import_file
from daemon.replay.hil import HilOptions
from drivers.obd2.dbc import load_dbc
from drivers.obd2.emulator.broadcaster import ImievBroadcaster
from drivers.obd2.motion import MotionSample, ScriptedMotion
from drivers.obd2.state import Gear
from drivers.sick.ldmrs.scan import decode_scan as decode_ldmrs
from drivers.sick.ldmrs.synthetic import synthetic_scan_body

pytestmark = pytest.mark.timeout(120)
CAN_FRAME = "can_msgs/msg/Frame"
CAN_FRAME_MSG = "std_msgs/Header header\nuint32 id\nbool is_rtr\nbool is_extended\nbool is_error\nuint8 dlc\n" \
                "uint8[8] data\n"
T0_NS = 1_700_000_000 * NS_PER_S
SECONDS = 1.5
SPEED_MPS = 2.0


def _store(ros1: bool) -> Any:
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(CAN_FRAME_MSG, CAN_FRAME))
    return store


def _header(store: Any, ros1: bool, t_ns: int, frame: str) -> Any:
    stamp = store.types["builtin_interfaces/msg/Time"](sec=t_ns // NS_PER_S, nanosec=t_ns % NS_PER_S)
    header = store.types["std_msgs/msg/Header"]
    return header(seq=0, stamp=stamp, frame_id=frame) if ros1 else header(stamp=stamp, frame_id=frame)


def _laser_scan(store: Any, ros1: bool, t_ns: int, frame: str) -> Any:
    n = 541
    angles = np.radians(-135 + 0.5 * np.arange(n))
    ranges = (6.0 + np.cos(3 * angles)).astype(np.float32)
    return store.types["sensor_msgs/msg/LaserScan"](
        header=_header(store, ros1, t_ns, frame), angle_min=-math.radians(135), angle_max=math.radians(135),
        angle_increment=math.radians(0.5), time_increment=1 / 36000, scan_time=0.02, range_min=0.05,
        range_max=50.0, ranges=ranges, intensities=np.zeros(0, np.float32))


def _cloud(store: Any, ros1: bool, t_ns: int, k: int) -> Any:
    scan = decode_ldmrs(synthetic_scan_body(k))
    xyz = scan.xyz_m[scan.valid].astype(np.float32)
    field_t = store.types["sensor_msgs/msg/PointField"]
    fields = [field_t(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate("xyz")]
    return store.types["sensor_msgs/msg/PointCloud2"](
        header=_header(store, ros1, t_ns, "ldmrs"), height=1, width=len(xyz), fields=fields, is_bigendian=False,
        point_step=12, row_step=12 * len(xyz), data=np.frombuffer(xyz.tobytes(), np.uint8), is_dense=True)


def _can_frames(dbc_path: Path) -> list[tuple[int, Any]]:
    """The ECU emulator's broadcast (sans-IO) over the bag's span: (time, python-can message)."""
    motion = ScriptedMotion([(0.0, MotionSample(SPEED_MPS, 0.0, Gear.D))])
    broadcaster = ImievBroadcaster(load_dbc(dbc_path), motion, start_ns=T0_NS)
    frames = []
    for ms in range(int(SECONDS * 1000)):
        now = T0_NS + ms * 1_000_000
        frames.extend((now, msg) for msg in broadcaster.due(now))
    return frames


def write_bag(path: Path, ros1: bool, dbc_path: Path) -> dict[str, int]:
    store = _store(ros1)
    topics = {"/lms_left/scan": "sensor_msgs/msg/LaserScan", "/lms_right/scan": "sensor_msgs/msg/LaserScan",
              "/ldmrs/cloud": "sensor_msgs/msg/PointCloud2", "/can0/received_messages": CAN_FRAME}
    if ros1:
        from rosbags.rosbag1 import Writer as Writer1
        writer: Any = Writer1(path)
        serialize = store.serialize_ros1
    else:
        from rosbags.rosbag2 import Writer as Writer2
        writer = Writer2(path, version=9)
        serialize = store.serialize_cdr
    messages: list[tuple[int, str, Any]] = []
    for k in range(int(SECONDS * 50)):
        t = T0_NS + k * 20_000_000
        messages += [(t + 1_000_000, "/lms_left/scan", _laser_scan(store, ros1, t, "lms_left")),
                     (t + 11_000_000, "/lms_right/scan", _laser_scan(store, ros1, t + 10_000_000, "lms_right"))]
    for k in range(int(SECONDS * 12.5)):
        t = T0_NS + k * 80_000_000
        messages.append((t + 5_000_000, "/ldmrs/cloud", _cloud(store, ros1, t, k)))
    for t, msg in _can_frames(dbc_path):
        data = np.zeros(8, np.uint8)
        data[:len(msg.data)] = list(msg.data)
        messages.append((t, "/can0/received_messages", store.types[CAN_FRAME](
            header=_header(store, ros1, t, "can0"), id=msg.arbitration_id, is_rtr=False, is_extended=False,
            is_error=False, dlc=msg.dlc, data=data)))
    counts: dict[str, int] = {}
    with writer:
        conns = {topic: writer.add_connection(topic, msgtype, typestore=store) for topic, msgtype in topics.items()}
        for t, topic, message in sorted(messages, key=lambda item: item[0]):
            writer.write(conns[topic], t, serialize(message, topics[topic]))
            counts[topic] = counts.get(topic, 0) + 1
    return counts


@pytest.mark.parametrize("ros1", [True, False], ids=["ros1", "ros2"])
async def test_a_bag_replays_hil_to_the_daemon_which_decides_on_every_lidar(tmp_path: Path, ros1: bool) -> None:
    config = private_config()
    bag = tmp_path / ("drive.bag" if ros1 else "drive_bag")
    counts = write_bag(bag, ros1, config.can.dbc)
    log_path = tmp_path / "drive.mcap"
    report = import_file(bag, log_path, config=config, bus=str(config.can.channel))
    assert report.damage is None
    assert report.messages[f"/can/{config.can.channel}"] == counts["/can0/received_messages"]
    decisions, replay, links = await daemon_on_replay(log_path, config, HilOptions())
    sent = replay.report.scans_sent
    assert sent == {"lms_left": counts["/lms_left/scan"], "lms_right": counts["/lms_right/scan"],
                    "ldmrs": counts["/ldmrs/cloud"]}
    # the daemon's drivers decoded the emulators' telegrams: the held first scan, then every scan of the bag
    for name, scans in links.items():
        held = replay.report.scans_held[name]
        assert sent[name] - 1 <= scans <= sent[name] + held, f"{name}: {scans} decoded, {sent[name]} + {held} sent"
    full = [d for d in decisions if d.status == "full" and d.trigger == "lms_left"]
    assert len(full) >= 0.8 * counts["/lms_left/scan"] - 10
    assert all(set(d.sensors_used) == {"lms_left", "lms_right", "ldmrs"} for d in full)
    assert all(d.vehicle_speed_mps == pytest.approx(SPEED_MPS, abs=0.05) for d in full)
