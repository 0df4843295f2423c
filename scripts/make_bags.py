#!/usr/bin/env python3
"""
Write the rosbag2 bags of the paper's hand closing and opening around the 0.020 m cube.

    .venv/bin/python scripts/make_bags.py    # -> test/data/bags/paper_close_open_{sqlite3,mcap}/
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

**A recording as real ones look** (:func:`write_recording`, ``--recording``): the same story,
but the joint states are on a namespaced topic (``/servo/out/state``) under the driver's
names ``q0`` … ``q31`` (``q{4f+j-1}`` is ``finger{f}_joint{j}``;
:data:`RECORDING_RENAMES`, written as ``servo_q_names.yaml``), with two topics a replay here
cannot or need not play (``/fmu/out/vehicle_odometry`` of type
``px4_msgs/msg/VehicleOdometry``, whose Python package is not installed, and ``/chatter``),
and one late joint state at the end (stamped 0.5 s before the one played before it: the
node refuses it as out of order).  Any storage, metadata version 5 (what ROS 2 Humble
writes), 8 or 9.  ``test/data/bags/`` holds one: :data:`RECORDING_NAME`, sqlite3, version 5.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
import shutil
import sys

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: where the bags live (small: about 0.1 MB each)
OUT_DIR = ROOT / 'test' / 'data' / 'bags'
BAG_NAME = 'paper_close_open'
STORAGES = ('sqlite3', 'mcap')
#: the first message's stamp: 2023-11-14T22:13:20Z
BASE_TIME_NS = 1_700_000_000 * 1_000_000_000
RATE_HZ = 10.0
POSE_OFFSET_NS = 50_000_000
JOINT_STATES_TOPIC = '/joint_states'
OBJECT_POSE_TOPIC = '/cage_node/object_pose'
FRAME = 'hand_base'
INSIDE_Z = 0.015   # the cube's centre inside the closed hand (m)
ABOVE_Z = 0.060    # above the fingertips (which meet near z = 0.038 m)


@dataclass(frozen=True)
class Phase:
    """
    ``[start, end)`` seconds from the first message; the hand's scale and the cube's height.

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
    Phase('open', 0.0, 1.0, (0.0, 0.0), INSIDE_Z),
    Phase('closing', 1.0, 3.0, (0.0, 1.0), INSIDE_Z),
    Phase('closed', 3.0, 4.5, (1.0, 1.0), INSIDE_Z),
    Phase('lifted', 4.5, 6.0, (1.0, 1.0), ABOVE_Z),
    Phase('closed_again', 6.0, 7.5, (1.0, 1.0), INSIDE_Z),
    Phase('opening', 7.5, 9.5, (1.0, 0.0), INSIDE_Z),
    Phase('open_again', 9.5, 10.5, (0.0, 0.0), INSIDE_Z),
)
DURATION = TIMELINE[-1].end


def phase_at(t: float) -> Phase:
    """Return the phase holding ``t`` seconds from the start."""
    for phase in TIMELINE:
        if phase.start <= t < phase.end:
            return phase
    raise ValueError(f't = {t} s is outside the timeline [0, {DURATION})')


def phase_of_stamp(stamp_ns: int) -> Phase:
    """Return the phase of a joint state by its header stamp (nanoseconds)."""
    return phase_at((stamp_ns - BASE_TIME_NS) / 1e9)


def tick_times() -> np.ndarray:
    """Seconds from the start of every joint state (10 Hz)."""
    n = int(round(DURATION * RATE_HZ))
    return np.arange(n) / RATE_HZ


def hand_scale(t: float) -> float:
    p = phase_at(t)
    a, b = p.scale
    return a + (b - a) * (t - p.start) / (p.end - p.start)


def messages(typestore, joint_topic: str = JOINT_STATES_TOPIC, joint_name=None):
    """
    ``(timestamp_ns, topic, msgtype, message)`` in time order (rosbags message objects).

    ``joint_name``: the recorded name of each of the hand's joints (default: the URDF's).
    """
    from cage_ros.model.hand import Hand

    hand = Hand.paper()
    joints = list(hand.joint_names)
    paper = np.array([hand.default_positions()[j] for j in joints])
    names = [joint_name(j) for j in joints] if joint_name is not None else joints
    T = typestore.types
    Time, Header = T['builtin_interfaces/msg/Time'], T['std_msgs/msg/Header']
    JointState = T['sensor_msgs/msg/JointState']
    PoseStamped, Pose = T['geometry_msgs/msg/PoseStamped'], T['geometry_msgs/msg/Pose']
    Point, Quaternion = T['geometry_msgs/msg/Point'], T['geometry_msgs/msg/Quaternion']

    def header(ns: int, frame: str = ''):
        return Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000),
                      frame_id=frame)

    empty = np.zeros(0, dtype=np.float64)
    for t in tick_times():
        ns = BASE_TIME_NS + int(round(t * 1e9))
        js = JointState(header=header(ns), name=names,
                        position=(hand_scale(t) * paper).astype(np.float64),
                        velocity=empty, effort=empty)
        yield ns, joint_topic, 'sensor_msgs/msg/JointState', js
        pns = ns + POSE_OFFSET_NS
        pose = PoseStamped(header=header(pns, FRAME), pose=Pose(
            position=Point(x=0.0, y=0.0, z=phase_at(t).object_z),
            orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)))
        yield pns, OBJECT_POSE_TOPIC, 'geometry_msgs/msg/PoseStamped', pose


def _qos(depth: int = 10):
    """
    Return the QoS that joint_state_publisher offers.

    Reliable, volatile, keep last ``depth``.
    """
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    zero = QosTime(sec=0, nsec=0)
    return Qos(history=QosHistory.KEEP_LAST, depth=depth, reliability=QosReliability.RELIABLE,
               durability=QosDurability.VOLATILE, deadline=zero, lifespan=zero,
               liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=zero,
               avoid_ros_namespace_conventions=False)


def write_bag(path: Path, storage: str, version: int = 9, stream=None) -> int:
    """
    Write the bag to the new directory ``path``; returns the number of messages.

    ``stream``: ``(timestamp_ns, topic, msgtype, message)`` to write (default
    :func:`messages`), given a typestore; ``version`` 5 is written as 8 and then rewritten
    (:func:`downgrade_to_v5`; rosbags writes versions 8 and 9).
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import get_typestore, Stores

    typestore = get_typestore(Stores.ROS2_JAZZY)
    plugin = {'sqlite3': StoragePlugin.SQLITE3, 'mcap': StoragePlugin.MCAP}[storage]
    if version not in (5, 8, 9):
        raise ValueError(f'metadata version must be 5, 8 or 9, got {version}')
    writer = Writer(path, version=8 if version == 5 else version, storage_plugin=plugin)
    count = 0
    if version != 5:  # custom_data arrived with version 6
        writer.set_custom_data('generator', 'cage_ros scripts/make_bags.py')
    writer.open()
    try:
        connections = {}
        for ns, topic, msgtype, msg in (stream or messages)(typestore):
            if topic not in connections:
                connections[topic] = writer.add_connection(
                    topic, msgtype, typestore=typestore, offered_qos_profiles=[_qos()])
            writer.write(connections[topic], ns, typestore.serialize_cdr(msg, msgtype))
            count += 1
    finally:
        writer.close()
    if version == 5:
        downgrade_to_v5(path, storage)
    return count


def downgrade_to_v5(path: Path, storage: str) -> None:
    """
    Rewrite a version-8 bag as ROS 2 Humble writes version 5.

    ``metadata.yaml`` without ``custom_data``, ``ros_distro`` and the topics'
    ``type_description_hash``; for sqlite3 also the database as Humble's plugin makes it (schema 3:
    no ``message_definitions`` table, no ``type_description_hash`` column, the metadata row at
    version 5).
    """
    import sqlite3

    import yaml

    meta_path = Path(path) / 'metadata.yaml'
    meta = yaml.safe_load(meta_path.read_text())
    info = meta['rosbag2_bagfile_information']
    info['version'] = 5
    info.pop('custom_data', None)
    info.pop('ros_distro', None)
    for topic in info['topics_with_message_count']:
        topic['topic_metadata'].pop('type_description_hash', None)
    text = yaml.safe_dump(meta, sort_keys=False)
    meta_path.write_text(text)
    if storage == 'sqlite3':
        db = Path(path) / info['relative_file_paths'][0]
        conn = sqlite3.connect(db)
        try:
            conn.executescript(
                'DROP TABLE message_definitions;'
                'ALTER TABLE topics DROP COLUMN type_description_hash;'
                "UPDATE schema SET schema_version = 3, ros_distro = 'humble';")
            conn.execute('UPDATE metadata SET metadata_version = 5, metadata = ?', (text,))
            conn.commit()
            conn.execute('VACUUM')
        finally:
            conn.close()


# ------------------------------------------------------------------- a recording as real ones look

RECORDING_NAME = 'servo_q_names_sqlite3_v5'
RECORDING_JOINT_TOPIC = '/servo/out/state'
RECORDING_RENAMES_FILE = 'servo_q_names.yaml'
ODOMETRY_TOPIC, ODOMETRY_TYPE = '/fmu/out/vehicle_odometry', 'px4_msgs/msg/VehicleOdometry'
CHATTER_TOPIC = '/chatter'
#: a cut-down px4_msgs/msg/VehicleOdometry (its package is not installed: not decodable here)
ODOMETRY_MSG = 'uint64 timestamp\nfloat32[3] position\nfloat32[4] q\n'
#: seconds from the start: a joint state stamped 0.5 s before the previous one (refused as late)
LATE_AT, LATE_STAMP = 10.45, 9.9


def recording_name(joint: str) -> str:
    """Return the driver's name of a paper-hand joint: ``finger{f}_joint{j}`` → ``q{4f+j-1}``."""
    f, j = joint.removeprefix('finger').split('_joint')
    return f'q{4 * int(f) + int(j) - 1}'


def recording_renames() -> dict[str, str]:
    """``q0: finger0_joint1`` … for the 32 joints (what ``servo_q_names.yaml`` holds)."""
    from cage_ros.model.hand import Hand

    return {recording_name(j): j for j in Hand.paper().joint_names}


def recording_messages(typestore):
    """Return the story as a driver would record it (see the module docstring), in time order."""
    from rosbags.typesys import get_types_from_msg

    typestore.register(get_types_from_msg(ODOMETRY_MSG, ODOMETRY_TYPE))
    T = typestore.types
    Odometry, String = T[ODOMETRY_TYPE], T['std_msgs/msg/String']
    out = list(messages(typestore, RECORDING_JOINT_TOPIC, recording_name))
    joint_msgs = [m for m in out if m[1] == RECORDING_JOINT_TOPIC]
    by_stamp = {ns: msg for ns, topic, _, msg in joint_msgs}
    late = by_stamp[BASE_TIME_NS + int(round(LATE_STAMP * 1e9))]
    out.append((BASE_TIME_NS + int(round(LATE_AT * 1e9)), RECORDING_JOINT_TOPIC,
                'sensor_msgs/msg/JointState', late))
    for k, t in enumerate(tick_times()[::5]):
        ns = BASE_TIME_NS + int(round(t * 1e9)) + 20_000_000
        out.append((ns, ODOMETRY_TOPIC, ODOMETRY_TYPE, Odometry(
            timestamp=np.uint64(ns // 1000), position=np.zeros(3, dtype=np.float32),
            q=np.array([0, 0, 0, 1], dtype=np.float32))))
        if k % 4 == 0:
            out.append((ns + 1_000_000, CHATTER_TOPIC, 'std_msgs/msg/String',
                        String(data=f'tick {k}')))
    out.sort(key=lambda m: m[0])
    return out


def write_recording(path: Path, storage: str = 'sqlite3', version: int = 5) -> int:
    """Write :func:`recording_messages` to the new directory ``path``; the number of messages."""
    return write_bag(path, storage, version, stream=recording_messages)


def write_renames(path: Path) -> None:
    """Write the rename table of the recording (``q0: finger0_joint1`` per line)."""
    lines = ["# q names of the servo driver -> the paper hand's URDF joints (cage-ros replay "
             '--rename-file)']
    lines += [f'{a}: {b}' for a, b in recording_renames().items()]
    Path(path).write_text('\n'.join(lines) + '\n')


def bag_path(storage: str, out_dir: Path = OUT_DIR) -> Path:
    return Path(out_dir) / f'{BAG_NAME}_{storage}'


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--out', type=Path, default=OUT_DIR,
                        help=f'output folder (default {OUT_DIR})')
    parser.add_argument('--recording', type=Path, metavar='DIR',
                        help='write only a recording as real ones look, to the new folder DIR')
    parser.add_argument('--storage', choices=STORAGES, default='sqlite3', help='with --recording')
    parser.add_argument('--version', type=int, choices=(5, 8, 9), default=5,
                        help='with --recording')
    args = parser.parse_args(argv)
    if args.recording is not None:
        if args.recording.exists():
            parser.error(f'{args.recording} exists')
        n = write_recording(args.recording, args.storage, args.version)
        print(f'wrote {args.recording} ({args.storage}, metadata version {args.version}, {n} '
              'messages)')
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    for storage in STORAGES:
        path = bag_path(storage, args.out)
        if path.exists():
            shutil.rmtree(path)
        n = write_bag(path, storage)
        size = sum(f.stat().st_size for f in path.iterdir())
        print(f'wrote {path} ({storage}, {n} messages, {DURATION:g} s, {size / 1024:.0f} KiB)')
    path = Path(args.out) / RECORDING_NAME
    if path.exists():
        shutil.rmtree(path)
    n = write_recording(path, 'sqlite3', 5)
    write_renames(Path(args.out) / RECORDING_RENAMES_FILE)
    print(f'wrote {path} (sqlite3, metadata version 5, {n} messages) and {RECORDING_RENAMES_FILE}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
