#!/usr/bin/env python3
"""Write the rosbag2 bags of the paper's hand closing and opening around the 0.020 m cube.

    .venv/bin/python scripts/make_bags.py            # -> test/data/bags/paper_close_open_{sqlite3,mcap}/
    .venv/bin/python scripts/make_bags.py --out DIR

Both bags hold the same messages, one in each rosbag2 storage (sqlite3 ``.db3`` and MCAP),
with a ``metadata.yaml`` of format version 9 (what ROS 2 Jazzy writes), so that
``ros2 bag play`` on a full ROS install reads them as well as ``cage-ros replay`` here.
Messages are serialised with rosbags' own CDR serialiser (no ROS install needed).

Topics (10 Hz, header stamps = bag receive times, starting at ``BASE_TIME_NS``):

* ``/joint_states`` (sensor_msgs/msg/JointState): the 32 joints of the paper hand, every
  joint at ``scale × its paper angle`` (50/40/40/40 degrees at scale 1);
* ``/cage_node/object_pose`` (geometry_msgs/msg/PoseStamped, frame ``hand_base``): the cube's
  pose, as a tracker would stream it, 50 ms after each joint state.

The story (:data:`TIMELINE`; the replay test and ``make demo`` use it): the open hand
(the cube escapes), the fingers close (caged), the tracker reports the cube above the
fingertips (it escapes from there), back inside (caged), the fingers open (escapes).
"""

from __future__ import annotations

import argparse
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: where the bags live (small: about 0.1 MB each)
OUT_DIR = ROOT / "test" / "data" / "bags"
BAG_NAME = "paper_close_open"
STORAGES = ("sqlite3", "mcap")
#: the first message's stamp: 2023-11-14T22:13:20Z
BASE_TIME_NS = 1_700_000_000 * 1_000_000_000
RATE_HZ = 10.0
POSE_OFFSET_NS = 50_000_000
JOINT_STATES_TOPIC = "/joint_states"
OBJECT_POSE_TOPIC = "/cage_node/object_pose"
FRAME = "hand_base"
INSIDE_Z = 0.015   # the cube's centre inside the closed hand (m)
ABOVE_Z = 0.060    # above the fingertips (which meet near z = 0.038 m)


@dataclass(frozen=True)
class Phase:
    """``[start, end)`` seconds from the first message; the hand's scale and the cube's height.

    ``hold``: posture and pose stay constant through the phase (the replay test expects a
    verdict for each hold); otherwise the scale goes linearly from ``scale[0]`` to ``scale[1]``.
    """

    label: str
    start: float
    end: float
    scale: tuple[float, float]
    object_z: float

    @property
    def hold(self) -> bool:
        return self.scale[0] == self.scale[1]


TIMELINE: tuple[Phase, ...] = (
    Phase("open", 0.0, 1.0, (0.0, 0.0), INSIDE_Z),
    Phase("closing", 1.0, 3.0, (0.0, 1.0), INSIDE_Z),
    Phase("closed", 3.0, 4.5, (1.0, 1.0), INSIDE_Z),
    Phase("lifted", 4.5, 6.0, (1.0, 1.0), ABOVE_Z),
    Phase("closed_again", 6.0, 7.5, (1.0, 1.0), INSIDE_Z),
    Phase("opening", 7.5, 9.5, (1.0, 0.0), INSIDE_Z),
    Phase("open_again", 9.5, 10.5, (0.0, 0.0), INSIDE_Z),
)
DURATION = TIMELINE[-1].end


def phase_at(t: float) -> Phase:
    """The phase holding ``t`` seconds from the start."""
    for phase in TIMELINE:
        if phase.start <= t < phase.end:
            return phase
    raise ValueError(f"t = {t} s is outside the timeline [0, {DURATION})")


def phase_of_stamp(stamp_ns: int) -> Phase:
    """The phase of a joint state by its header stamp (nanoseconds)."""
    return phase_at((stamp_ns - BASE_TIME_NS) / 1e9)


def tick_times() -> np.ndarray:
    """Seconds from the start of every joint state (10 Hz)."""
    n = int(round(DURATION * RATE_HZ))
    return np.arange(n) / RATE_HZ


def hand_scale(t: float) -> float:
    p = phase_at(t)
    a, b = p.scale
    return a + (b - a) * (t - p.start) / (p.end - p.start)


def messages(typestore):
    """``(timestamp_ns, topic, msgtype, message)`` in time order (rosbags message objects)."""
    from cage_ros.hand import Hand

    hand = Hand.paper()
    names = list(hand.joint_names)
    paper = np.array([hand.default_positions()[j] for j in names])
    T = typestore.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    JointState = T["sensor_msgs/msg/JointState"]
    PoseStamped, Pose = T["geometry_msgs/msg/PoseStamped"], T["geometry_msgs/msg/Pose"]
    Point, Quaternion = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]

    def header(ns: int, frame: str = ""):
        return Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id=frame)

    empty = np.zeros(0, dtype=np.float64)
    for t in tick_times():
        ns = BASE_TIME_NS + int(round(t * 1e9))
        js = JointState(header=header(ns), name=names,
                        position=(hand_scale(t) * paper).astype(np.float64),
                        velocity=empty, effort=empty)
        yield ns, JOINT_STATES_TOPIC, "sensor_msgs/msg/JointState", js
        pns = ns + POSE_OFFSET_NS
        pose = PoseStamped(header=header(pns, FRAME), pose=Pose(
            position=Point(x=0.0, y=0.0, z=phase_at(t).object_z),
            orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)))
        yield pns, OBJECT_POSE_TOPIC, "geometry_msgs/msg/PoseStamped", pose


def _qos(depth: int = 10):
    """The QoS that joint_state_publisher offers: reliable, volatile, keep last ``depth``."""
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                    QosReliability, QosTime)

    zero = QosTime(sec=0, nsec=0)
    return Qos(history=QosHistory.KEEP_LAST, depth=depth, reliability=QosReliability.RELIABLE,
               durability=QosDurability.VOLATILE, deadline=zero, lifespan=zero,
               liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=zero,
               avoid_ros_namespace_conventions=False)


def write_bag(path: Path, storage: str) -> int:
    """Write the bag to the new directory ``path``; returns the number of messages."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    plugin = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}[storage]
    writer = Writer(path, version=9, storage_plugin=plugin)
    count = 0
    writer.set_custom_data("generator", "cage_ros scripts/make_bags.py")
    writer.open()
    try:
        connections = {}
        for ns, topic, msgtype, msg in messages(typestore):
            if topic not in connections:
                connections[topic] = writer.add_connection(
                    topic, msgtype, typestore=typestore, offered_qos_profiles=[_qos()])
            writer.write(connections[topic], ns, typestore.serialize_cdr(msg, msgtype))
            count += 1
    finally:
        writer.close()
    return count


def bag_path(storage: str, out_dir: Path = OUT_DIR) -> Path:
    return Path(out_dir) / f"{BAG_NAME}_{storage}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=OUT_DIR, help=f"output folder (default {OUT_DIR})")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for storage in STORAGES:
        path = bag_path(storage, args.out)
        if path.exists():
            shutil.rmtree(path)
        n = write_bag(path, storage)
        size = sum(f.stat().st_size for f in path.iterdir())
        print(f"wrote {path} ({storage}, {n} messages, {DURATION:g} s, {size / 1024:.0f} KiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
