"""``cage-ros replay BAG``: play ``joint_states`` (and ``~/object_pose``) from a rosbag2 bag.

The bag is read with the pure-Python ``rosbags`` library (sqlite3 ``.db3`` and MCAP
storage alike) and its messages are published with their recorded timing (scaled by
``--rate``), as ``ros2 bag play`` would, on the topics they were recorded on (``--remap``
moves them).  Played are the topics whose last name is ``joint_states``
(sensor_msgs/msg/JointState) and ``object_pose`` (geometry_msgs/msg/PoseStamped); the
others are skipped.  Header stamps are published as recorded.

A bag without a joint_states topic, a folder that is not a bag, or a damaged bag is a clear
error (:class:`BagError`, exit status 2).

Before the bag is handed to ``rosbags``: its ``metadata.yaml`` must be a regular file of at
most :data:`MAX_METADATA_BYTES`, without YAML aliases, and every storage file it lists must
be a regular file (a FIFO or a device would block the reader); MCAP chunks that would
decompress to more than :data:`MAX_CHUNK_BYTES` are refused.  Error messages are one line.
"""

from __future__ import annotations

import math
import os
import stat
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

#: the largest metadata.yaml read (bytes)
MAX_METADATA_BYTES = 16 * 1024 * 1024
#: the largest uncompressed MCAP chunk accepted (bytes); rosbag2 writes chunks of a few MB
MAX_CHUNK_BYTES = 256 * 1024 * 1024

#: message types played, by the last name of the topic
PLAYABLE = {
    "joint_states": "sensor_msgs/msg/JointState",
    "object_pose": "geometry_msgs/msg/PoseStamped",
}


class BagError(Exception):
    """A bag that cannot be played; the message says which and why, on one line."""

    def __init__(self, message="", *args):
        lines = [line.strip() for line in str(message).splitlines()]
        super().__init__(" ".join(line for line in lines if line), *args)


@dataclass(frozen=True)
class Track:
    """One played topic of the bag."""

    topic: str       # as recorded
    out_topic: str   # where it is published (after --remap)
    msgtype: str     # e.g. sensor_msgs/msg/JointState
    count: int


@dataclass
class PlayStats:
    published: dict = field(default_factory=dict)  # out_topic -> count
    loops: int = 0
    wall_time: float = 0.0
    last_stamp_ns: dict = field(default_factory=dict)  # out_topic -> header stamp (ns) of the last message

    @property
    def total(self) -> int:
        return sum(self.published.values())


def _one_line(text) -> str:
    """``text`` on one line (library messages often span several), at most 300 characters."""
    line = " ".join(str(text).split())
    return line if len(line) <= 300 else line[:297] + "..."


def _stat(path: Path):
    try:
        return os.stat(path)
    except (OSError, ValueError):  # missing, a name too long, a NUL byte
        return None


def _bag_dir(path) -> Path:
    p = Path(path)
    st = _stat(p)
    if st is not None and stat.S_ISREG(st.st_mode) and p.suffix in (".db3", ".mcap", ".yaml"):
        p = p.parent  # a storage file or metadata.yaml inside the bag folder
        st = _stat(p)
    if st is None:
        raise BagError(f"bag not found: {_one_line(path)}")
    meta = _stat(p / "metadata.yaml")
    if not stat.S_ISDIR(st.st_mode) or meta is None or not stat.S_ISREG(meta.st_mode):
        raise BagError(f"{path} is not a rosbag2 bag (a folder with metadata.yaml and .db3/.mcap files)")
    if meta.st_size > MAX_METADATA_BYTES:
        raise BagError(f"bag {p}: metadata.yaml is {meta.st_size} bytes; at most {MAX_METADATA_BYTES} "
                       "are supported")
    return p


def _check_metadata(bag: Path) -> None:
    """Refuse what would make ``rosbags`` misbehave before it reads anything: an unparsable or
    alias-laden metadata.yaml, and storage files that are missing or not regular files."""
    from .scene import SceneError, load_yaml_text

    try:
        text = (bag / "metadata.yaml").read_bytes()[:MAX_METADATA_BYTES + 1].decode("utf-8")
        data = load_yaml_text(text, "metadata.yaml", max_bytes=MAX_METADATA_BYTES)
    except (OSError, UnicodeDecodeError) as exc:
        raise BagError(f"cannot read bag {bag}: metadata.yaml: {_one_line(exc)}") from None
    except SceneError as exc:
        raise BagError(f"cannot read bag {bag}: {_one_line(exc)}") from None
    info = data.get("rosbag2_bagfile_information") if isinstance(data, dict) else None
    if not isinstance(info, dict):
        raise BagError(f"cannot read bag {bag}: metadata.yaml has no 'rosbag2_bagfile_information' "
                       "mapping")
    files = info.get("relative_file_paths", [])
    if not isinstance(files, list) or not all(isinstance(f, str) and f for f in files):
        raise BagError(f"cannot read bag {bag}: metadata.yaml: 'relative_file_paths' must be a list "
                       "of file names")
    for name in files:
        st = _stat(bag / name)
        if st is None:
            raise BagError(f"cannot read bag {bag}: storage file {_one_line(name)!r} listed in "
                           "metadata.yaml is missing")
        if not stat.S_ISREG(st.st_mode):
            raise BagError(f"cannot read bag {bag}: storage file {_one_line(name)!r} is not a regular file")


def _open_reader(path: Path):
    from rosbags.rosbag2 import Reader

    _check_metadata(path)
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:  # rosbags raises ReaderError, sqlite3 and YAML errors …
        raise BagError(f"cannot read bag {path}: {_one_line(exc)}") from None
    try:
        inner = getattr(reader, "storage", reader)  # rosbags 0.11: Reader wraps a DirectoryReader
        for storage in getattr(inner, "storages", None) or getattr(reader, "storages", None) or ():
            for chunk in getattr(storage, "chunks", ()):
                size = int(getattr(chunk, "uncompressed_size", 0))
                if size > MAX_CHUNK_BYTES:
                    raise BagError(f"cannot read bag {path}: an MCAP chunk would decompress to {size} "
                                   f"bytes; at most {MAX_CHUNK_BYTES} are supported")
    except BaseException:
        reader.close()
        raise
    return reader


def parse_remaps(remaps) -> dict[str, str]:
    """``['/a:=/b', …]`` → ``{'/a': '/b'}``."""
    out = {}
    for item in remaps or ():
        src, sep, dst = item.partition(":=")
        if not sep or not src or not dst:
            raise BagError(f"--remap expects FROM:=TO, got {item!r}")
        out[src] = dst
    return out


def inspect_bag(path, remaps: dict[str, str] | None = None) -> list[Track]:
    """The bag's playable topics; raises :class:`BagError` if there is no joint_states topic."""
    bag = _bag_dir(path)
    remaps = remaps or {}
    reader = _open_reader(bag)
    try:
        tracks, others = [], []
        for topic, info in sorted(reader.topics.items()):
            base = topic.rstrip("/").rsplit("/", 1)[-1]
            if PLAYABLE.get(base) == info.msgtype:
                tracks.append(Track(topic, remaps.get(topic, topic), info.msgtype, info.msgcount))
            else:
                others.append(f"{topic} ({info.msgtype})")
    finally:
        reader.close()
    if not any(t.msgtype == PLAYABLE["joint_states"] for t in tracks):
        listed = ", ".join(others) or "none"
        raise BagError(f"bag {bag} has no joint_states topic of type sensor_msgs/msg/JointState "
                       f"(its topics: {listed})")
    return tracks


def _message_class(msgtype: str):
    import importlib

    pkg, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def _stamp_ns(msg) -> int:
    stamp = msg.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def play(node, path, rate: float = 1.0, loop: bool = False, remaps: dict[str, str] | None = None,
         wait_for_subscribers: float = 5.0, stop: threading.Event | None = None,
         on_publish=None, qos_depth: int = 10) -> PlayStats:
    """Publish the bag's playable messages from ``node`` with the recorded timing.

    Parameters
    ----------
    node : an rclpy node (it need not be spinning: publishing needs no executor).
    rate : playback speed factor (2.0 = twice as fast).
    loop : start again at the end until ``stop`` is set.
    wait_for_subscribers : wait up to this many seconds for a subscriber on the
        joint_states topic before playing (messages sent before discovery are lost).
    stop : set it to end the playback early.
    on_publish : called as ``on_publish(out_topic, msg)`` after each message.

    Raises
    ------
    BagError : no joint_states topic, a damaged bag or message.
    """
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.serialization import deserialize_message

    if not (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0):
        raise BagError(f"rate must be a finite number > 0, got {rate!r}")
    bag = _bag_dir(path)
    tracks = inspect_bag(bag, remaps)
    stop = stop or threading.Event()
    qos = QoSProfile(depth=qos_depth, reliability=ReliabilityPolicy.RELIABLE)
    pubs = {t.topic: (node.create_publisher(_message_class(t.msgtype), t.out_topic, qos),
                      _message_class(t.msgtype), t.out_topic) for t in tracks}
    stats = PlayStats(published={t.out_topic: 0 for t in tracks})
    try:
        joint_pub = next(p for t, (p, cls, _) in pubs.items()
                         if cls.__name__ == "JointState")
        deadline = time.monotonic() + max(0.0, wait_for_subscribers)
        while joint_pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            if stop.wait(0.02):
                return stats
        t_start = time.monotonic()
        while not stop.is_set():
            _play_once(bag, pubs, rate, stop, stats, deserialize_message, on_publish)
            stats.loops += 1
            if not loop:
                break
        stats.wall_time = time.monotonic() - t_start
        return stats
    finally:
        for pub, _, _ in pubs.values():
            node.destroy_publisher(pub)


def _play_once(bag: Path, pubs: dict, rate: float, stop: threading.Event, stats: PlayStats,
               deserialize_message, on_publish) -> None:
    reader = _open_reader(bag)
    try:
        connections = [c for c in reader.connections if c.topic in pubs]
        wall0 = time.monotonic()
        bag0 = None
        try:
            for conn, timestamp, raw in reader.messages(connections=connections):
                if bag0 is None:
                    bag0 = timestamp
                due = wall0 + (timestamp - bag0) / 1e9 / rate
                delay = due - time.monotonic()
                if delay > 0 and stop.wait(delay):
                    return
                if stop.is_set():
                    return
                pub, cls, out_topic = pubs[conn.topic]
                try:
                    msg = deserialize_message(bytes(raw), cls)
                except Exception as exc:
                    raise BagError(f"bag {bag}: a message on {conn.topic} at t={timestamp} ns "
                                   f"cannot be decoded as {conn.msgtype}: {_one_line(exc)}") from None
                pub.publish(msg)
                stats.published[out_topic] += 1
                stats.last_stamp_ns[out_topic] = _stamp_ns(msg)
                if on_publish is not None:
                    on_publish(out_topic, msg)
        except BagError:
            raise
        except Exception as exc:  # damaged storage discovered while reading
            raise BagError(f"cannot read bag {bag}: {_one_line(exc)}") from None
    finally:
        reader.close()


# ----------------------------------------------------------------------------- the command


def add_parser(subparsers) -> None:
    """Register ``cage-ros replay`` (called from :func:`cage_ros.cli.build_parser`)."""
    p = subparsers.add_parser(
        "replay", help="play joint_states (and ~/object_pose) from a rosbag2 bag into the graph",
        description=__doc__.split("\n\n")[1].replace("\n", " "))
    p.add_argument("bag", help="the bag folder (with metadata.yaml), sqlite3 or MCAP storage")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1.0)")
    p.add_argument("--loop", action="store_true", help="play again and again until interrupted")
    p.add_argument("--remap", action="append", default=[], metavar="FROM:=TO",
                   help="publish a recorded topic on another name (repeatable)")
    p.add_argument("--wait-for-subscriber", type=float, default=5.0, metavar="S",
                   help="wait up to S seconds for a joint_states subscriber first (default 5)")
    p.add_argument("--quiet", action="store_true", help="no summary")
    p.set_defaults(func=cmd_replay)


def ensure_local_dds() -> None:
    """Keep DDS discovery on this machine unless the caller chose otherwise."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


def cmd_replay(args) -> int:
    try:
        remaps = parse_remaps(args.remap)
        tracks = inspect_bag(args.bag, remaps)
        if not (math.isfinite(args.rate) and args.rate > 0):
            raise BagError(f"--rate must be a finite number > 0, got {args.rate}")
    except BagError as exc:
        print(f"cage-ros replay: error: {exc}", file=sys.stderr)
        return 2
    ensure_local_dds()
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("cage_replay", context=context)
    if not args.quiet:
        for t in tracks:
            arrow = f" -> {t.out_topic}" if t.out_topic != t.topic else ""
            print(f"playing {t.topic}{arrow} ({t.msgtype}, {t.count} messages)", file=sys.stderr)
    stop = threading.Event()
    try:
        stats = play(node, args.bag, rate=args.rate, loop=args.loop, remaps=remaps,
                     wait_for_subscribers=args.wait_for_subscriber, stop=stop)
    except BagError as exc:
        print(f"cage-ros replay: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        stop.set()
        print("interrupted", file=sys.stderr)
        return 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    if not args.quiet:
        counts = ", ".join(f"{topic}: {n}" for topic, n in stats.published.items())
        print(f"played {stats.total} messages ({counts}) in {stats.wall_time:.2f} s", file=sys.stderr)
    return 0
