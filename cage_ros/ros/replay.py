"""
``cage-ros replay BAG``: play a rosbag2 recording's joint states (and object poses) into the graph.

The bag is read with the pure-Python ``rosbags`` library (sqlite3 ``.db3`` and MCAP storage,
metadata versions 1 to 9) and the chosen topics are published with their recorded timing
(scaled by ``--rate``) and header stamps, as ``ros2 bag play`` would.  Topics are chosen by
their full recorded names: by default the JointState topics whose last name is
``joint_states`` and the PoseStamped topics whose last name is ``object_pose``; ``--remap
/recorded/name:=joint_states`` plays any recorded topic on another name (the ``ros2 bag play
--remaps`` convention) and ``--joint-states-topic /recorded/name`` names the one JointState
topic to play (published on ``joint_states``).  A bag whose only JointState topic has another
name is an error that names the topic and these options: nothing is guessed.  Joint names are
mapped onto the hand's before publishing (``--rename q0:=finger0_joint1``, ``--rename-file``,
``--joint-prefix STRIP:=ADD``; :mod:`cage_ros.model.joint_names`).

At the end (also after Ctrl-C or SIGTERM) a report says how many messages were played per
topic, which topics were skipped and why (type not decodable here, not selected), and what
each receiving node did with the joint states: its ``/diagnostics`` counters (accepted,
refused, late, ignored, clamped …) over the replay, its last refusal and the warnings it
logged on ``/rosout`` (unknown joint names with their closest matches among them).  The
object pose a replay published does not outlive it: each receiving cage node's object is put
back to its ``object_position``/``object_orientation`` parameters (``--keep-object-pose``
leaves it).  A second Ctrl-C skips the report's waiting.

A bag without a joint states topic, a folder that is not a bag, or a damaged bag is a clear
error (:class:`BagError`, exit status 2); an interrupted replay exits with 130.

Before the bag is handed to ``rosbags``: its ``metadata.yaml`` must be a regular file of at
most :data:`MAX_METADATA_BYTES`, without YAML aliases, and every storage file it lists must
be a regular file (a FIFO or a device would block the reader); MCAP chunks that would
decompress to more than :data:`MAX_CHUNK_BYTES` are refused.  Error messages are one line.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
import os
from pathlib import Path
import stat
import sys
import threading
import time

from ..engine.errors import OneLineError
from ..model.joint_names import build_map, IDENTITY, JointNameError, JointNameMap, parse_prefix

#: the largest metadata.yaml read (bytes)
MAX_METADATA_BYTES = 16 * 1024 * 1024
#: the largest uncompressed MCAP chunk accepted (bytes); rosbag2 writes chunks of a few MB
MAX_CHUNK_BYTES = 256 * 1024 * 1024

JOINT_STATE = 'sensor_msgs/msg/JointState'
POSE_STAMPED = 'geometry_msgs/msg/PoseStamped'
#: message types played by default, by the last name of the topic
PLAYABLE = {
    'joint_states': JOINT_STATE,
    'object_pose': POSE_STAMPED,
}
#: where ``--joint-states-topic`` publishes (relative: the replay node's namespace)
DEFAULT_JOINT_STATES_OUT = 'joint_states'


class BagError(OneLineError):
    """A bag that cannot be played; the message says which and why, on one line."""


def _one_line(text) -> str:
    """``text`` on one line (library messages often span several), at most 300 characters."""
    line = ' '.join(str(text).split())
    return line if len(line) <= 300 else line[:297] + '...'


def _stat(path: Path):
    try:
        return os.stat(path)
    except (OSError, ValueError):  # missing, a name too long, a NUL byte
        return None


def _bag_dir(path) -> Path:
    p = Path(path)
    st = _stat(p)
    if st is not None and stat.S_ISREG(st.st_mode) and p.suffix in ('.db3', '.mcap', '.yaml'):
        p = p.parent  # a storage file or metadata.yaml inside the bag folder
        st = _stat(p)
    if st is None:
        raise BagError(f'bag not found: {_one_line(path)}')
    meta = _stat(p / 'metadata.yaml')
    if not stat.S_ISDIR(st.st_mode) or meta is None or not stat.S_ISREG(meta.st_mode):
        raise BagError(f'{path} is not a rosbag2 bag (a folder with metadata.yaml and .db3/.mcap '
                       'files)')
    if meta.st_size > MAX_METADATA_BYTES:
        raise BagError(f'bag {p}: metadata.yaml is {meta.st_size} bytes; at most '
                       f'{MAX_METADATA_BYTES} '
                       'are supported')
    return p


def _check_metadata(bag: Path) -> None:
    """
    Refuse what would make ``rosbags`` misbehave before it reads anything.

    An unparsable or alias-laden metadata.yaml, and storage files that are missing or not regular
    files.
    """
    from ..model.safe_yaml import load_yaml_text, YamlError

    try:
        text = (bag / 'metadata.yaml').read_bytes()[:MAX_METADATA_BYTES + 1].decode('utf-8')
        data = load_yaml_text(text, 'metadata.yaml', max_bytes=MAX_METADATA_BYTES)
    except (OSError, UnicodeDecodeError) as exc:
        raise BagError(f'cannot read bag {bag}: metadata.yaml: {_one_line(exc)}') from None
    except YamlError as exc:
        raise BagError(f'cannot read bag {bag}: {_one_line(exc)}') from None
    info = data.get('rosbag2_bagfile_information') if isinstance(data, dict) else None
    if not isinstance(info, dict):
        raise BagError(f'cannot read bag {bag}: metadata.yaml has no '
                       "'rosbag2_bagfile_information' "
                       'mapping')
    files = info.get('relative_file_paths', [])
    if not isinstance(files, list) or not all(isinstance(f, str) and f for f in files):
        raise BagError(f"cannot read bag {bag}: metadata.yaml: 'relative_file_paths' must be a "
                       'list '
                       'of file names')
    for name in files:
        st = _stat(bag / name)
        if st is None:
            raise BagError(f'cannot read bag {bag}: storage file {_one_line(name)!r} listed in '
                           'metadata.yaml is missing')
        if not stat.S_ISREG(st.st_mode):
            raise BagError(f'cannot read bag {bag}: storage file {_one_line(name)!r} is not a '
                           'regular file')


def _open_reader(path: Path):
    from rosbags.rosbag2 import Reader

    _check_metadata(path)
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:  # rosbags raises ReaderError, sqlite3 and YAML errors …
        raise BagError(f'cannot read bag {path}: {_one_line(exc)}') from None
    try:
        inner = getattr(reader, 'storage', reader)  # rosbags 0.11: Reader wraps a DirectoryReader
        for storage in getattr(inner, 'storages', None) or getattr(reader, 'storages', None) or ():
            for chunk in getattr(storage, 'chunks', ()):
                size = int(getattr(chunk, 'uncompressed_size', 0))
                if size > MAX_CHUNK_BYTES:
                    raise BagError(f'cannot read bag {path}: an MCAP chunk would decompress to '
                                   f'{size} '
                                   f'bytes; at most {MAX_CHUNK_BYTES} are supported')
    except BaseException:
        reader.close()
        raise
    return reader


# ----------------------------------------------------------------------------- choosing topics


def parse_remaps(remaps) -> dict[str, str]:
    """
    ``['/a:=/b', …]`` → ``{'/a': '/b'}``.

    (the ``ros2 bag play --remaps`` convention; the recorded name may be written without its
    leading slash).
    """
    out = {}
    for item in remaps or ():
        src, sep, dst = str(item).partition(':=')
        src, dst = src.strip(), dst.strip()
        if not sep or not src.strip('/') or not dst:
            raise BagError(f'--remap expects /recorded/name:=new_name, got {_one_line(item)!r}')
        src = _absolute(src)
        if out.get(src, dst) != dst:
            raise BagError(f'--remap: {src} is remapped twice, to {out[src]} and {dst}')
        out[src] = dst
    return out


def _absolute(name: str) -> str:
    """Return a recorded topic name as rosbag2 stores it: absolute, no trailing slash."""
    return '/' + str(name).strip().strip('/')


def undecodable_reason(msgtype: str) -> str:
    """
    Why messages of ``msgtype`` cannot be decoded here ('' when they can).

    The Python message package must be importable (``px4_msgs`` is not, in this venv).
    """
    import importlib

    parts = str(msgtype).split('/')
    if len(parts) != 3 or parts[1] != 'msg' or not all(parts):
        return f'type {msgtype!r} is not a ROS 2 message type (pkg/msg/Name)'
    try:
        module = importlib.import_module(f'{parts[0]}.msg')
    except Exception:  # noqa: BLE001 - ImportError, or a broken package
        return f'type not decodable here (no Python message package {parts[0]!r})'
    if not hasattr(module, parts[2]):
        return f'type not decodable here ({parts[0]}.msg has no {parts[2]})'
    return ''


def _message_class(msgtype: str):
    import importlib

    pkg, _, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), name)


@dataclass(frozen=True)
class Track:
    """One played topic of the bag."""

    topic: str       # as recorded
    out_topic: str   # where it is published (after --remap; as given, may be relative)
    msgtype: str     # e.g. sensor_msgs/msg/JointState
    count: int

    @property
    def is_joint_states(self) -> bool:
        return self.msgtype == JOINT_STATE


@dataclass(frozen=True)
class Skipped:
    """A topic of the bag that is not played, and why."""

    topic: str
    msgtype: str
    count: int
    reason: str


@dataclass(frozen=True)
class BagPlan:
    """What a replay of ``bag`` plays (``tracks``) and skips (``skipped``)."""

    bag: Path
    tracks: tuple[Track, ...]
    skipped: tuple[Skipped, ...]


def _topic_list(items, limit: int = 12) -> str:
    items = list(items)
    text = ', '.join(items[:limit]) + (f', … ({len(items)} in all)' if len(items) > limit else '')
    return text or 'none'


def plan_bag(path, remaps: dict[str, str] | None = None,
             joint_states_topic: str | None = None) -> BagPlan:
    """
    Choose the bag's topics to play, by their full recorded names.

    Played: the JointState topics whose last name is ``joint_states`` — or, when
    ``joint_states_topic`` is given, that one topic alone, published on ``joint_states``
    unless ``remaps`` says otherwise —, the PoseStamped topics whose last name is
    ``object_pose``, and every topic that ``remaps`` names (``{'/servo/out/state':
    'joint_states'}``: played, and published on ``joint_states``).  Everything else is
    skipped with a reason: the type cannot be decoded here, or the topic is not selected.

    Raises
    ------
    BagError : the bag cannot be read; a remap or ``joint_states_topic`` names a topic the bag
        does not have (or one of the wrong type, or undecodable); no JointState topic is
        selected — then the message names the bag's JointState topics and the options that
        play one (never guessed silently).

    """
    bag = _bag_dir(path)
    remaps = {_absolute(k): v for k, v in (remaps or {}).items()}
    reader = _open_reader(bag)
    try:
        topics = {topic: (info.msgtype, info.msgcount) for topic, info in reader.topics.items()}
    finally:
        reader.close()
    listed = _topic_list(f'{t} ({m})' for t, (m, _) in sorted(topics.items()))
    joint_topics = sorted(t for t, (m, _) in topics.items() if m == JOINT_STATE)
    for src in remaps:
        if src not in topics:
            raise BagError(f'--remap {src}:={remaps[src]}: bag {bag} has no topic {src} (its '
                           f'topics: {listed})')
    chosen = None
    if joint_states_topic is not None:
        chosen = _absolute(joint_states_topic)
        if chosen not in topics:
            raise BagError(f'--joint-states-topic {joint_states_topic}: bag {bag} has no topic '
                           f'{chosen} '
                           f'(its {JOINT_STATE} topics: {_topic_list(joint_topics)})')
        if topics[chosen][0] != JOINT_STATE:
            raise BagError(f'--joint-states-topic {joint_states_topic}: {chosen} is of type '
                           f"{topics[chosen][0]}, not {JOINT_STATE} (the bag's {JOINT_STATE} "
                           'topics: '
                           f'{_topic_list(joint_topics)})')

    tracks, skipped = [], []
    for topic, (msgtype, count) in sorted(topics.items()):
        base = topic.rstrip('/').rsplit('/', 1)[-1]
        if chosen is not None and msgtype == JOINT_STATE:
            selected = topic == chosen or topic in remaps
            out = remaps.get(topic, DEFAULT_JOINT_STATES_OUT if topic == chosen else topic)
        else:
            selected = topic in remaps or PLAYABLE.get(base) == msgtype
            out = remaps.get(topic, topic)
        why_not = undecodable_reason(msgtype)
        if selected and why_not:
            raise BagError(f'bag {bag}: topic {topic} is selected but its {why_not} ({msgtype})')
        if selected:
            tracks.append(Track(topic, out, msgtype, count))
        elif why_not:
            skipped.append(Skipped(topic, msgtype, count, why_not))
        elif msgtype == JOINT_STATE:
            skipped.append(Skipped(topic, msgtype, count,
                                   f'not selected (--joint-states-topic {topic} or --remap '
                                   f'{topic}:=joint_states plays it)'))
        else:
            skipped.append(Skipped(topic, msgtype, count,
                                   'not selected (only joint states and object poses are played '
                                   'by '
                                   f'default; --remap {topic}:=NAME plays it)'))
    if not any(t.is_joint_states for t in tracks):
        if not joint_topics:
            raise BagError(f'bag {bag} has no joint_states topic of type {JOINT_STATE} (its '
                           f'topics: {listed})')
        if len(joint_topics) == 1:
            (only,) = joint_topics
            raise BagError(
                f'bag {bag} has no joint_states topic, but one {JOINT_STATE} topic: {only} '
                f'({topics[only][1]} messages); play it with --joint-states-topic {only} '
                '(published on '
                f'joint_states) or --remap {only}:=joint_states')
        raise BagError(
            f'bag {bag} has no joint_states topic, but {len(joint_topics)} {JOINT_STATE} topics: '
            f"{_topic_list(f'{t} ({topics[t][1]} messages)' for t in joint_topics)}; choose one "
            'with '
            '--joint-states-topic NAME (published on joint_states) or --remap NAME:=joint_states')
    return BagPlan(bag, tuple(tracks), tuple(skipped))


def inspect_bag(path, remaps: dict[str, str] | None = None,
                joint_states_topic: str | None = None) -> list[Track]:
    """Return the bag's played topics (:func:`plan_bag`'s ``tracks``); raises :class:`BagError`."""
    return list(plan_bag(path, remaps, joint_states_topic).tracks)


# ----------------------------------------------------------------------------- playing


#: at most this many distinct reasons for messages not published are kept
MAX_DROP_REASONS = 20


@dataclass
class PlayStats:
    published: dict = field(default_factory=dict)  # out_topic (as given) -> count
    played: dict = field(default_factory=dict)  # recorded topic -> count
    not_published: dict = field(default_factory=dict)  # reason -> count (e.g. a mapping collision)
    loops: int = 0
    wall_time: float = 0.0
    # out_topic -> header stamp (ns) of the last message
    last_stamp_ns: dict = field(default_factory=dict)
    interrupted: bool = False  # ``stop`` was set before the end
    subscriber_found: bool = False  # a joint_states subscriber was there before playing

    @property
    def total(self) -> int:
        return sum(self.published.values())

    def drop(self, reason: str) -> None:
        if reason not in self.not_published and len(self.not_published) >= MAX_DROP_REASONS:
            reason = 'other reasons'
        self.not_published[reason] = self.not_published.get(reason, 0) + 1


def _stamp_ns(msg) -> int | None:
    header = getattr(msg, 'header', None)
    if header is None:
        return None
    stamp = header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def play(node, path, rate: float = 1.0, loop: bool = False, remaps: dict[str, str] | None = None,
         wait_for_subscribers: float = 5.0, stop: threading.Event | None = None,
         on_publish=None, qos_depth: int = 10, joint_states_topic: str | None = None,
         names: JointNameMap | None = None, stats: PlayStats | None = None,
         plan: BagPlan | None = None) -> PlayStats:
    """
    Publish the bag's chosen messages from ``node`` with the recorded timing.

    Parameters
    ----------
    node
        an rclpy node (it need not be spinning: publishing needs no executor).
    path
        the bag (see :func:`plan_bag`).
    rate
        playback speed factor (2.0 = twice as fast).
    loop
        start again at the end until ``stop`` is set.
    remaps, joint_states_topic
        which topics, published where (:func:`plan_bag`).
    names
        the joint-name mapping applied to every JointState's ``name`` before it is
        published (:mod:`cage_ros.model.joint_names`); a message it cannot map (two names would
        become one) is not published and counted in ``stats.not_published``.
    wait_for_subscribers
        wait up to this many seconds for a subscriber on the
        joint_states topic before playing (messages sent before discovery are lost).
    stop
        set it to end the playback early (``stats.interrupted`` tells).
    on_publish
        called as ``on_publish(out_topic, msg)`` after each message.
    qos_depth
        the history depth of the publishers' QoS (reliable).
    stats
        filled in place as the replay goes (read it after ``stop``), else a new one.
    plan
        :func:`plan_bag`'s result, if already made (``remaps``/``joint_states_topic`` unused).

    Raises
    ------
    BagError : no joint_states topic, a damaged bag or message.

    """
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.serialization import deserialize_message

    if not (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0):
        raise BagError(f'rate must be a finite number > 0, got {rate!r}')
    plan = plan or plan_bag(path, remaps, joint_states_topic)
    names = names or IDENTITY
    stop = stop or threading.Event()
    qos = QoSProfile(depth=qos_depth, reliability=ReliabilityPolicy.RELIABLE)
    stats = stats if stats is not None else PlayStats()
    pubs = {}
    try:
        for t in plan.tracks:
            cls = _message_class(t.msgtype)
            try:
                pub = node.create_publisher(cls, t.out_topic, qos)
            except Exception as exc:  # an invalid topic name (rclpy's InvalidTopicNameException …)
                raise BagError(f'cannot publish {t.topic} on {t.out_topic!r}: '
                               f'{_one_line(exc)}') from None
            pubs[t.topic] = (pub, cls, t.out_topic, t.is_joint_states and not names.is_identity)
            stats.published.setdefault(t.out_topic, 0)
            stats.played.setdefault(t.topic, 0)
        joint_pubs = [p for t, (p, *_rest) in pubs.items() if plan_track(plan, t).is_joint_states]
        deadline = time.monotonic() + max(0.0, wait_for_subscribers)
        while (
            not all(p.get_subscription_count() for p in joint_pubs) and time.monotonic() < deadline
        ):
            if stop.wait(0.02):
                stats.interrupted = True
                return stats
        stats.subscriber_found = any(p.get_subscription_count() for p in joint_pubs)
        t_start = time.monotonic()
        try:
            while not stop.is_set():
                _play_once(plan.bag, pubs, rate, stop, stats, deserialize_message, on_publish,
                           names)
                stats.loops += 1
                if not loop:
                    break
        finally:
            stats.interrupted = stop.is_set()
            stats.wall_time = time.monotonic() - t_start
        return stats
    finally:
        _linger(pubs.values())
        for pub, *_rest in pubs.values():
            node.destroy_publisher(pub)


#: after the last message, publishers live this long (s) before they are destroyed: a
#: publisher destroyed at once can take its last samples with it
LINGER_S = 0.3


def _linger(pubs) -> None:
    from rclpy.duration import Duration

    deadline = time.monotonic() + LINGER_S
    for pub, *_rest in pubs:
        try:
            pub.wait_for_all_acked(Duration(seconds=max(0.0, deadline - time.monotonic())))
        except Exception:  # noqa: BLE001 - best effort; the sleep below still applies
            pass
    time.sleep(max(0.0, min(0.1, deadline - time.monotonic())))


def plan_track(plan: BagPlan, topic: str) -> Track:
    return next(t for t in plan.tracks if t.topic == topic)


def _play_once(bag: Path, pubs: dict, rate: float, stop: threading.Event, stats: PlayStats,
               deserialize_message, on_publish, names: JointNameMap) -> None:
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
                pub, cls, out_topic, rename = pubs[conn.topic]
                try:
                    msg = deserialize_message(bytes(raw), cls)
                except Exception as exc:
                    raise BagError(f'bag {bag}: a message on {conn.topic} at t={timestamp} ns '
                                   f'cannot be decoded as {conn.msgtype}: '
                                   f'{_one_line(exc)}') from None
                if rename:
                    try:
                        msg.name = names.apply(list(msg.name))
                    except JointNameError as exc:
                        stats.drop(f'{conn.topic}: {exc}')
                        continue
                pub.publish(msg)
                stats.published[out_topic] += 1
                stats.played[conn.topic] += 1
                stamp = _stamp_ns(msg)
                if stamp is not None:
                    stats.last_stamp_ns[out_topic] = stamp
                if on_publish is not None:
                    on_publish(out_topic, msg)
        except BagError:
            raise
        except Exception as exc:  # damaged storage discovered while reading
            raise BagError(f'cannot read bag {bag}: {_one_line(exc)}') from None
    finally:
        reader.close()


# ----------------------------------------------------------------------------- the node's side


#: keys of the node's /diagnostics values that count intake outcomes (reported as deltas)
_COUNTER_PREFIXES = ('joint_states_', 'object_poses_')
#: most distinct warnings of a node kept for the report
MAX_NODE_MESSAGES = 12


@dataclass(frozen=True)
class NodeId:
    """A node of the graph: ``namespace`` ('/' or '/ns') and ``name``."""

    namespace: str
    name: str

    @property
    def fqn(self) -> str:
        return f"{self.namespace.rstrip('/')}/{self.name}"


@dataclass
class NodeIntake:
    """What one node did with the replay's messages, from its /diagnostics and /rosout."""

    node: NodeId
    counts: dict = field(default_factory=dict)  # counter key -> change during the replay
    baseline: bool = False  # a reading from before the replay was there (else: counts since start)
    last_refusal: str = ''
    warnings: list = field(default_factory=list)  # distinct WARN/ERROR log lines of the node
    # VerdictChange on its ~/verdict during the replay
    verdicts: list = field(default_factory=list)


@dataclass(frozen=True)
class VerdictChange:
    """A verdict of a node that differs from its previous one."""

    node: NodeId
    stamp_ns: int  # the joint state's stamp it answers
    verdict: str  # CAGED, ESCAPES …
    certified: bool
    free_components: int
    received: float  # time.monotonic()

    def line(self, first_stamp_ns: int | None = None) -> str:
        when = (f't={(self.stamp_ns - first_stamp_ns) / 1e9:6.2f} s' if first_stamp_ns is not None
                and self.stamp_ns >= first_stamp_ns else 't=   -    ')
        cert = ' (certified)' if self.certified else ''
        return (f'{self.node.fqn}: {when}  {self.verdict}{cert}, '
                f'{self.free_components} free components')


class NodeWatch:
    """
    The replay's view of the nodes it plays into.

    Their ``/diagnostics`` counters (the status named ``'<node name>: …'`` with
    ``joint_states_accepted``…) and their warnings on ``/rosout``. Needs ``node`` to be spun by an
    executor.
    """

    def __init__(self, node):
        from diagnostic_msgs.msg import DiagnosticArray
        from rcl_interfaces.msg import Log
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        self._node = node
        self._lock = threading.Condition()
        self._readings: dict[str, list] = {}  # node name -> [(monotonic, values), …] (last 2)
        self._logs: dict[str, list] = {}  # logger name -> distinct messages
        volatile = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50,
                              reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.VOLATILE)
        self._subs = [node.create_subscription(DiagnosticArray, '/diagnostics',
                                               self._on_diagnostics, volatile),
                      node.create_subscription(Log, '/rosout', self._on_log, volatile)]
        self._verdicts: dict[NodeId, list] = {}

    def watch_verdicts(self, target: NodeId, on_change=None) -> bool:
        """
        Follow ``target``'s ``~/verdict`` (cage_ros_interfaces/msg/CageVerdict).

        Keeping each change; ``on_change(VerdictChange)`` is called for each (in the executor's
        thread). False when the interface package is not there or the node is already followed.
        """
        try:
            from cage_ros_interfaces.msg import CageVerdict
            from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

            from .ros_convert import stamp_to_ns, verdict_name
        except ImportError:
            return False
        if target in self._verdicts:
            return False
        changes = self._verdicts[target] = []
        latched = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)

        def on_verdict(msg) -> None:
            change = VerdictChange(target, stamp_to_ns(msg.header.stamp),
                                   verdict_name(msg.verdict),
                                   bool(msg.certified), int(msg.free_components), time.monotonic())
            with self._lock:
                last = changes[-1] if changes else None
                if last is not None and (last.verdict,
                                         last.certified) == (change.verdict, change.certified):
                    return
                if len(changes) < 10_000:
                    changes.append(change)
            if on_change is not None:
                on_change(change)

        self._subs.append(self._node.create_subscription(CageVerdict, f'{target.fqn}/verdict',
                                                         on_verdict, latched))
        return True

    def verdict_changes(self, target: NodeId, after: float = -math.inf) -> list:
        with self._lock:
            return [c for c in self._verdicts.get(target, ()) if c.received > after]

    def close(self) -> None:
        for sub in self._subs:
            self._node.destroy_subscription(sub)
        self._subs = []

    def _on_diagnostics(self, msg) -> None:
        now = time.monotonic()
        with self._lock:
            for status in msg.status:
                values = {kv.key: kv.value for kv in status.values}
                if 'joint_states_accepted' not in values:
                    continue
                name = status.name.split(':', 1)[0].strip()
                self._readings.setdefault(name, []).append((now, values))
                del self._readings[name][:-2]
            self._lock.notify_all()

    def _on_log(self, msg) -> None:
        from rcl_interfaces.msg import Log

        if msg.level < Log.WARN:
            return
        with self._lock:
            kept = self._logs.setdefault(msg.name, [])
            text = _one_line(msg.msg)
            if text not in kept and len(kept) < MAX_NODE_MESSAGES:
                kept.append(text)

    def reading(self, name: str, after: float = -math.inf):
        """
        Return the newest ``(time, values)`` of node ``name`` received after ``after``.

        Or None.
        """
        with self._lock:
            got = [r for r in self._readings.get(name, ()) if r[0] > after]
            return got[-1] if got else None

    def wait_reading(self, name: str, after: float, timeout: float,
                     stop: threading.Event | None = None,
                     until=None):
        """
        Wait for a reading of ``name`` after ``after``; the newest such reading, or None.

        Wait up to ``timeout`` s for a reading of ``name`` after ``after`` (and, if given,
        for which ``until(values)`` holds); the newest such reading, or the newest after
        ``after`` at the deadline, or None.
        """
        deadline = time.monotonic() + max(0.0, timeout)
        with self._lock:
            while True:
                got = [r for r in self._readings.get(name, ()) if r[0] > after]
                if got and (until is None or until(got[-1][1])):
                    return got[-1]
                left = deadline - time.monotonic()
                if left <= 0 or (stop is not None and stop.is_set()):
                    return got[-1] if got else None
                self._lock.wait(min(left, 0.05))

    def warnings(self, node: NodeId) -> list[str]:
        """Distinct WARN/ERROR messages that ``node`` logged since the watch began."""
        logger = '.'.join(p for p in node.namespace.strip('/').split('/') if p)
        logger = f'{logger}.{node.name}' if logger else node.name
        with self._lock:
            return list(self._logs.get(logger, ()))


#: the name the graph gives an endpoint whose node it has not discovered yet
_UNKNOWN_NODE = '_NODE_NAME_UNKNOWN_'


def subscribers(node, topic: str) -> list[NodeId]:
    """
    Return the other nodes subscribed to ``topic`` (resolved as ``node`` would publish it).

    Those whose names are known yet (a subscription is often discovered before its node's name).
    """
    resolved = node.resolve_topic_name(topic)
    me = NodeId(node.get_namespace(), node.get_name())
    out = []
    for info in node.get_subscriptions_info_by_topic(resolved):
        nid = NodeId(info.node_namespace, info.node_name)
        if nid != me and nid not in out and _UNKNOWN_NODE not in info.node_name:
            out.append(nid)
    return out


def _int(text) -> int | None:
    try:
        return int(text)
    except (TypeError, ValueError):
        return None


def intake_delta(before: dict | None, after: dict) -> dict[str, int]:
    """
    Return the changes of the intake counters between two /diagnostics readings.

    ``before`` None: the counters of ``after`` as they are.
    """
    out = {}
    for key, value in after.items():
        if not key.startswith(_COUNTER_PREFIXES) and key != 'stamp_resets':
            continue
        now = _int(value)
        if now is None:
            continue
        then = _int((before or {}).get(key, 0))
        out[key] = now - (then or 0)
    return out


def _taken(values: dict, before: dict | None) -> int:
    """Joint states the node has dealt with (accepted + refused + ignored) since ``before``."""
    d = intake_delta(before, values)
    return sum(d.get(f'joint_states_{k}', 0) for k in ('accepted', 'refused', 'ignored'))


# ----------------------------------------------------------------------------- restoring the pose


@dataclass(frozen=True)
class PoseRestore:
    """The outcome of putting a node's object back to its parameters after the replay."""

    node: NodeId
    ok: bool
    detail: str  # the pose put back, or why not


#: the parameters that hold a cage node's configured object pose
POSE_PARAMETERS = ('object_position', 'object_orientation')


def _call(client, request, timeout: float):
    """Call a service and wait (the node is spun elsewhere); the response or None."""
    done = threading.Event()
    future = client.call_async(request)
    future.add_done_callback(lambda _f: done.set())
    if not done.wait(timeout):
        client.remove_pending_request(future)
        return None
    return future.result()


def restore_object_pose(node, target: NodeId, timeout: float = 3.0) -> PoseRestore | None:
    """
    Put ``target``'s object back where its parameters say.

    Put ``target``'s object back where its parameters say (``object_position``,
    ``object_orientation``): read them and set them again, both at once — cage_node moves the
    monitored object to them whenever they are set.  ``None`` when ``target`` has no such
    parameters (not a cage node); needs ``node`` to be spun by an executor.
    """
    from rcl_interfaces.msg import ParameterType
    from rcl_interfaces.srv import GetParameters, SetParametersAtomically
    from rclpy.parameter import Parameter

    get = node.create_client(GetParameters, f'{target.fqn}/get_parameters')
    put = node.create_client(SetParametersAtomically, f'{target.fqn}/set_parameters_atomically')
    try:
        if not (
            get.wait_for_service(timeout_sec=timeout) and put.wait_for_service(timeout_sec=timeout)
        ):
            return PoseRestore(target, False,
                               f'its parameter services did not answer within {timeout:g} s')
        got = _call(get, GetParameters.Request(names=list(POSE_PARAMETERS)), timeout)
        if got is None:
            return PoseRestore(target, False,
                               f'get_parameters did not answer within {timeout:g} s')
        if len(got.values) != 2 or any(
            v.type != ParameterType.PARAMETER_DOUBLE_ARRAY for v in got.values
        ):
            return None
        position, orientation = (list(v.double_array_value) for v in got.values)
        request = SetParametersAtomically.Request(parameters=[
            Parameter(POSE_PARAMETERS[0], Parameter.Type.DOUBLE_ARRAY,
                      position).to_parameter_msg(),
            Parameter(POSE_PARAMETERS[1], Parameter.Type.DOUBLE_ARRAY,
                      orientation).to_parameter_msg()])
        res = _call(put, request, timeout)
        if res is None:
            return PoseRestore(target, False,
                               f'set_parameters_atomically did not answer within {timeout:g} s')
        if not res.result.successful:
            return PoseRestore(target, False, f'the node refused: {_one_line(res.result.reason)}')
        fmt = lambda xs: '[' + ', '.join(f'{x:g}' for x in xs) + ']'  # noqa: E731
        return PoseRestore(target, True, f'object_position {fmt(position)} m, '
                                         f'object_orientation {fmt(orientation)}')
    finally:
        node.destroy_client(get)
        node.destroy_client(put)


# ------------------------------------------------------------------------ a replay with its report


@dataclass
class ReplayReport:
    """Everything ``cage-ros replay`` says at the end (:func:`format_report`)."""

    plan: BagPlan
    stats: PlayStats
    names: JointNameMap = IDENTITY
    intake: list = field(default_factory=list)  # NodeIntake, one per node the joint states reached
    restored: list = field(default_factory=list)  # PoseRestore
    error: str = ''  # a BagError met while playing
    first_stamp_ns: int | None = None  # header stamp of the first joint state played
    started: float = math.inf  # time.monotonic() when the playback began


def replay(node, path, *, rate: float = 1.0, loop: bool = False,
           remaps: dict[str, str] | None = None,
           joint_states_topic: str | None = None, names: JointNameMap | None = None,
           wait_for_subscribers: float = 5.0, stop: threading.Event | None = None,
           hurry: threading.Event | None = None, report_wait: float = 3.0,
           restore_pose: bool = True,
           on_publish=None, plan: BagPlan | None = None, on_verdict=None) -> ReplayReport:
    """
    Play the bag, then report what the receiving nodes did with it.

    :func:`play` the bag, then report what the receiving nodes did with it and put their
    object pose back (what ``cage-ros replay`` runs; ``node`` must be spun by an executor).

    Before playing, a /diagnostics reading of each node subscribed to the joint states is
    awaited (up to ``min(report_wait, 1.5)`` s); after playing (to the end, or until ``stop``),
    another, up to ``report_wait`` s, until the node has dealt with every joint state played.
    Then, when an object pose was played and ``restore_pose``, each node subscribed to it that
    has ``object_position``/``object_orientation`` parameters gets its object put back there
    (:func:`restore_object_pose`).  ``hurry`` (a second Ctrl-C) skips the waits.  The verdicts
    of those nodes (their ``~/verdict``) are followed throughout: ``on_verdict(change,
    first_stamp_ns)`` is called for each change, and the report lists them.

    Raises
    ------
    BagError : as :func:`plan_bag` (before anything is published).  A BagError while playing
        (a damaged message) ends the playback; it is in ``report.error``, and the report and
        the restoring still happen.

    """
    plan = plan or plan_bag(path, remaps, joint_states_topic)
    names = names or IDENTITY
    stop = stop or threading.Event()
    hurry = hurry or threading.Event()
    stats = PlayStats()
    report = ReplayReport(plan, stats, names)
    watch = NodeWatch(node)
    try:
        joint_outs = sorted({t.out_topic for t in plan.tracks if t.is_joint_states})
        # subscribers first (as play() would), then the nodes' readings before the replay
        deadline = time.monotonic() + max(0.0, wait_for_subscribers)
        while (not all(subscribers(node, t) for t in joint_outs) and time.monotonic() < deadline
               and not stop.is_set()):
            stop.wait(0.02)
        targets = []
        for t in joint_outs:
            targets += [n for n in subscribers(node, t) if n not in targets]
        first_stamp: list[int] = []
        joint_out_names = set(joint_outs)

        def published(topic, msg):
            if not first_stamp and topic in joint_out_names:
                stamp = _stamp_ns(msg)
                if stamp:
                    first_stamp.append(stamp)
            if on_publish is not None:
                on_publish(topic, msg)

        def follow(target):
            watch.watch_verdicts(
                target,
                None
                if on_verdict is None
                else lambda change: on_verdict(change, first_stamp[0] if first_stamp else None),
            )

        for target in targets:
            follow(target)
        before = {}
        for target in targets:
            got = watch.wait_reading(target.name, -math.inf, min(report_wait, 1.5), stop=hurry)
            before[target] = got
        t_play = report.started = time.monotonic()
        try:
            play(node, plan.bag, rate=rate, loop=loop,
                 wait_for_subscribers=max(0.0, deadline - t_play),
                 stop=stop, on_publish=published, names=names, stats=stats, plan=plan)
        except BagError as exc:
            report.error = str(exc)
        t_end = time.monotonic()
        played = sum(n for topic, n in stats.played.items()
                     if plan_track(plan, topic).is_joint_states)
        for t in joint_outs:  # nodes whose names became known during the replay, if any
            targets += [n for n in subscribers(node, t) if n not in targets]
        for target in targets:
            follow(target)
        for target in targets:
            base = before.get(target)
            base_values = base[1] if base is not None else None
            got = watch.wait_reading(
                target.name, max(t_end, base[0] if base else t_play),
                0.0 if hurry.is_set() else report_wait,
                stop=hurry, until=lambda v, b=base_values: _taken(v, b) >= played)
            if got is None:
                got = watch.reading(target.name)
            intake = NodeIntake(target, baseline=base is not None, warnings=watch.warnings(target),
                                verdicts=watch.verdict_changes(target))
            if got is not None:
                intake.counts = intake_delta(base_values, got[1])
                refusal = got[1].get('last_refusal', '')
                refused = any(v > 0 for k, v in intake.counts.items() if k.endswith('_refused'))
                if refusal and (refused or refusal != (base_values or {}).get('last_refusal')):
                    intake.last_refusal = refusal
            report.intake.append(intake)
        if restore_pose and not hurry.is_set():
            pose_outs = sorted({t.out_topic for t in plan.tracks
                                if t.msgtype == POSE_STAMPED and stats.played.get(t.topic)})
            done = []
            for out in pose_outs:
                for target in subscribers(node, out):
                    if target in done:
                        continue
                    done.append(target)
                    outcome = restore_object_pose(node, target)
                    if outcome is not None:
                        report.restored.append(outcome)
        report.first_stamp_ns = first_stamp[0] if first_stamp else None
    finally:
        watch.close()
    return report


def format_report(report: ReplayReport) -> list[str]:
    """Return the end-of-replay report as lines (what ``cage-ros replay`` prints on stderr)."""
    stats, plan = report.stats, report.plan
    lines = []
    state = (
        'interrupted' if stats.interrupted else ('stopped by an error' if report.error else 'done')
    )
    lines.append(f'replay of {plan.bag.name} {state}: {stats.total} messages in '
                 f'{stats.wall_time:.2f} s'
                 + (f', {stats.loops} loops' if stats.loops > 1 else ''))
    for t in plan.tracks:
        arrow = f' -> {t.out_topic}' if t.out_topic != t.topic else ''
        mapped = (
            f' (names: {report.names.describe()})'
            if t.is_joint_states and not report.names.is_identity
            else ''
        )
        lines.append(f'  played  {t.topic}{arrow}: {stats.played.get(t.topic, 0)} of {t.count} '
                     f'messages{mapped}')
    for reason, n in stats.not_published.items():
        lines.append(f'  not published: {n} message(s): {reason}')
    for s in plan.skipped:
        lines.append(f'  skipped {s.topic} ({s.msgtype}, {s.count} messages): {s.reason}')
    if not report.intake and any(t.is_joint_states for t in plan.tracks):
        lines.append('  no node subscribed to the joint states: nothing took them')
    for intake in report.intake:
        c = intake.counts
        who = f'  node {intake.node.fqn}'
        if not c:
            lines.append(f'{who}: no /diagnostics reading (its intake counts are unknown)')
        else:
            since = '' if intake.baseline else ' (its counters: no reading from before the replay)'
            js = ', '.join(f"{k[len('joint_states_'):]} {v}" for k,
                           v in c.items() if k.startswith('joint_states_'))
            poses = ', '.join(f"{k[len('object_poses_'):]} {v}" for k, v in c.items()
                              if k.startswith('object_poses_'))
            lines.append(
                f'{who} took joint states: {js}'
                + (f'; object poses: {poses}' if poses else '')
                + since
            )
            played = sum(n for topic,
                         n in stats.played.items() if plan_track(plan, topic).is_joint_states)
            taken = sum(c.get(f'joint_states_{k}', 0) for k in ('accepted', 'refused', 'ignored'))
            if intake.baseline and taken < played:
                lines.append(f'    {played - taken} of the {played} joint states played were not '
                             'counted by the '
                             'node (dropped by its best-effort queue, or not delivered)')
        if intake.verdicts:
            shown = ' -> '.join(
                c.verdict + (' (before the replay)' if c.received <= report.started else '')
                for c in intake.verdicts[-20:]
            )
            more = f'… ({len(intake.verdicts)} in all) ' if len(intake.verdicts) > 20 else ''
            lines.append(f'    its verdicts: {more}{shown}')
        if intake.last_refusal:
            lines.append(f'    last refusal: {intake.last_refusal}')
        for text in intake.warnings:
            if text != intake.last_refusal:
                lines.append(f'    the node warned: {text}')
    for r in report.restored:
        if r.ok:
            lines.append(f'  object pose of {r.node.fqn} put back to its parameters: {r.detail}')
        else:
            lines.append(f'  object pose of {r.node.fqn} NOT put back: {r.detail} (set its '
                         'object_position '
                         'parameter to put it back)')
    return lines


# ----------------------------------------------------------------------------- the command


def add_parser(subparsers) -> None:
    """Register ``cage-ros replay`` (called from :func:`cage_ros.tools.cli.build_parser`)."""
    p = subparsers.add_parser(
        'replay', help='play joint_states (and ~/object_pose) from a rosbag2 bag into the graph',
        description=__doc__.split('\n\n')[1].replace('\n', ' ').replace('``', '')
        .replace(':mod:', ''))
    p.add_argument('bag', help='the bag folder (with metadata.yaml), sqlite3 or MCAP storage')
    p.add_argument('--rate', type=float, default=1.0, help='playback speed factor (default 1.0)')
    p.add_argument('--loop', action='store_true', help='play again and again until interrupted')
    p.add_argument('--remap', action='append', default=[], metavar='/RECORDED:=NAME',
                   help='play the recorded topic /RECORDED and publish it on NAME, as ros2 bag '
                        'play '
                        '--remaps does (repeatable); e.g. /servo/out/state:=joint_states')
    p.add_argument('--joint-states-topic', metavar='/RECORDED',
                   help='the recorded sensor_msgs/msg/JointState topic to play as the joint '
                        'states, '
                        'published on joint_states (or where --remap says); other JointState '
                        'topics '
                        'are then skipped')
    p.add_argument('--rename', action='append', default=[], metavar='FROM:=TO',
                   help="rename a recorded joint name to the hand's (repeatable), e.g. "
                        'q0:=finger0_joint1')
    p.add_argument('--rename-file', metavar='FILE.yaml',
                   help="a YAML file of renames, one 'recorded_name: hand_joint_name' per line "
                        '(--rename items override its entries)')
    p.add_argument('--joint-prefix', metavar='STRIP:=ADD',
                   help='replace the prefix STRIP of recorded joint names by ADD: right_hand_:= '
                        'strips '
                        'right_hand_, :=left_ adds left_ (names in the rename table are left '
                        'alone)')
    p.add_argument('--wait-for-subscriber', type=float, default=5.0, metavar='S',
                   help='wait up to S seconds for a joint_states subscriber first (default 5)')
    p.add_argument('--report-wait', type=float, default=3.0, metavar='S',
                   help="wait up to S seconds after the end for the nodes' /diagnostics, for the "
                        'report (default 3; 0: report what has arrived)')
    p.add_argument('--keep-object-pose', action='store_true',
                   help="leave the receiving node's object where the bag's last object_pose put "
                        'it '
                        '(default: put it back to its object_position/object_orientation '
                        'parameters)')
    p.add_argument('--quiet', action='store_true', help='no report, no verdict lines')
    p.set_defaults(func=cmd_replay)


def ensure_local_dds() -> None:
    """Keep DDS discovery on this machine unless the caller chose otherwise."""
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


def names_from_args(args) -> JointNameMap:
    """Return the joint-name mapping of ``--rename``, ``--rename-file`` and ``--joint-prefix``."""
    strip, add = parse_prefix(args.joint_prefix) if args.joint_prefix else ('', '')
    return build_map(args.rename, args.rename_file, strip, add)


def cmd_replay(args) -> int:
    try:
        remaps = parse_remaps(args.remap)
        if not (math.isfinite(args.rate) and args.rate > 0):
            raise BagError(f'--rate must be a finite number > 0, got {args.rate}')
        for opt in ('wait_for_subscriber', 'report_wait'):
            value = getattr(args, opt)
            if not (math.isfinite(value) and value >= 0):
                raise BagError(f"--{opt.replace('_', '-')} must be a finite number >= 0, got "
                               f'{value}')
        try:
            names = names_from_args(args)
        except JointNameError as exc:
            raise BagError(str(exc)) from None
        plan = plan_bag(args.bag, remaps, args.joint_states_topic)
    except BagError as exc:
        print(f'cage-ros replay: error: {exc}', file=sys.stderr)
        return 2
    ensure_local_dds()
    import signal

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    context = rclpy.Context()
    # args=[]: never sys.argv, whose FROM:=TO options rcl would take for remapping rules
    rclpy.init(args=[], context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('cage_replay', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spinner = threading.Thread(target=spin_executor, args=(executor, context),
                               name='cage_replay_executor',
                               daemon=True)
    spinner.start()
    if not args.quiet:
        for t in plan.tracks:
            arrow = f' -> {t.out_topic}' if t.out_topic != t.topic else ''
            print(f'playing {t.topic}{arrow} ({t.msgtype}, {t.count} messages)', file=sys.stderr)
        if not names.is_identity:
            print(f'joint names: {names.describe()}', file=sys.stderr)
    stop, hurry, finished = threading.Event(), threading.Event(), threading.Event()
    outcome: dict = {}

    def run():
        try:
            outcome['report'] = replay(node, plan.bag, rate=args.rate, loop=args.loop, names=names,
                                       wait_for_subscribers=args.wait_for_subscriber, stop=stop,
                                       hurry=hurry, report_wait=args.report_wait,
                                       restore_pose=not args.keep_object_pose, plan=plan,
                                       on_verdict=None if args.quiet else say_verdict)
        except BaseException as exc:  # noqa: BLE001 - handed to the main thread
            outcome['error'] = exc
        finally:
            finished.set()

    def say_verdict(change: VerdictChange, first_stamp_ns) -> None:
        print(f'  verdict {change.line(first_stamp_ns)}', file=sys.stderr, flush=True)

    def on_term(_signum, _frame):
        (hurry if stop.is_set() else stop).set()

    previous_term = signal.signal(signal.SIGTERM, on_term)
    worker = threading.Thread(target=run, name='cage_replay_player', daemon=True)
    worker.start()
    try:
        # an Event, not worker.join(): a KeyboardInterrupt inside Thread.join can leave the
        # thread looking finished while it still runs (CPython < 3.13)
        while not finished.is_set():
            try:
                finished.wait(0.1)
            except KeyboardInterrupt:  # Ctrl-C: stop, report, put the pose back; again: hurry
                if stop.is_set():
                    hurry.set()
                else:
                    stop.set()
                    if not args.quiet:
                        print('interrupted: reporting (Ctrl-C again to skip)', file=sys.stderr)
    finally:
        signal.signal(signal.SIGTERM, previous_term)
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        spinner.join(timeout=2.0)
    if 'error' in outcome:
        exc = outcome['error']
        if isinstance(exc, BagError):
            print(f'cage-ros replay: error: {exc}', file=sys.stderr)
            return 2
        raise exc
    report: ReplayReport = outcome['report']
    if not args.quiet:
        for line in format_report(report):
            print(line, file=sys.stderr)
        stats = report.stats
        counts = ', '.join(f'{topic}: {n}' for topic, n in stats.published.items())
        print(f'played {stats.total} messages ({counts}) in {stats.wall_time:.2f} s',
              file=sys.stderr)
    if report.error:
        print(f'cage-ros replay: error: {report.error}', file=sys.stderr)
        return 2
    return 130 if report.stats.interrupted else 0


def spin_executor(executor, context) -> None:
    """
    Spin ``executor`` until ``context`` shuts down (a thread's target).

    Spin_once in a loop, so that a transient error at shutdown does not end it early.
    """
    from rclpy.executors import ExternalShutdownException

    while context.ok():
        try:
            executor.spin_once(timeout_sec=0.1)
        except ExternalShutdownException:
            return
        except Exception:  # noqa: BLE001 - a transient race at shutdown
            if not context.ok():
                return
