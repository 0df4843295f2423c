"""
Bag replay: the recorded hand closing and opening around the 0.020 m cube, into cage_node.

The bags (test/data/bags/, written by scripts/make_bags.py, sqlite3 and MCAP) follow the
story of make_bags.TIMELINE.  Played into a node at twice the recorded speed, every verdict
whose joint-state stamp falls in a hold phase of the story must be that phase's answer
(ramps in between may give anything), each hold must get one, and ~/free_components must
follow the verdicts.  Also: `cage-ros replay` as a user runs it, and clear errors for bags
it cannot play.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path
import statistics
import subprocess
import sys
import time

from node_harness import Cage, CLOSED, graph, wait_until, watchdog  # noqa: F401 (autouse fixture)
import pytest
import yaml

pytest.importorskip('rclpy')
from cage_ros.model.joint_names import build_map  # noqa: E402, I100
from cage_ros.ros import replay  # noqa: E402
from cage_ros.ros.ros_convert import stamp_to_ns  # noqa: E402
from cage_ros.tools.cli import main as cli_main  # noqa: E402
from cage_ros_interfaces.msg import CageVerdict  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location('make_bags', ROOT / 'scripts' / 'make_bags.py')
make_bags = importlib.util.module_from_spec(_spec)
sys.modules.setdefault('make_bags', make_bags)
_spec.loader.exec_module(make_bags)

CAGED, ESCAPES = CageVerdict.CAGED, CageVerdict.ESCAPES
#: the answer of each hold phase of the story: (verdict, free components)
EXPECTED = {
    'open': (ESCAPES, 1),
    'closed': (CAGED, 2),
    'lifted': (ESCAPES, 2),        # the cube above the fingertips: outside the cage (still there)
    'closed_again': (CAGED, 2),
    'open_again': (ESCAPES, 1),
}
HOLDS = [p.label for p in make_bags.TIMELINE if p.hold]
END_NS = make_bags.BASE_TIME_NS + int(make_bags.DURATION * 1e9)


def bag(storage: str) -> Path:
    return make_bags.bag_path(storage)


def test_timeline_and_expectations_agree():
    assert HOLDS == list(EXPECTED), 'every hold phase of the story needs an expected answer'


def test_bags_match_their_generator(tmp_path):
    """The stored bags are what scripts/make_bags.py writes (regenerate them if this fails)."""
    from rosbags.rosbag2 import Reader

    assert make_bags.main(['--out', str(tmp_path)]) == 0
    for storage in make_bags.STORAGES:
        with (
            Reader(bag(storage)) as stored,
            Reader(make_bags.bag_path(storage, tmp_path)) as fresh,
        ):
            meta = yaml.safe_load((bag(storage) / 'metadata.yaml').read_text())
            assert meta['rosbag2_bagfile_information']['storage_identifier'] == storage
            assert meta['rosbag2_bagfile_information']['version'] == 9
            a = [(c.topic, t, bytes(d)) for c, t, d in stored.messages()]
            b = [(c.topic, t, bytes(d)) for c, t, d in fresh.messages()]
            assert a == b, f'{bag(storage)} differs from what scripts/make_bags.py writes'
            assert {t.msgtype for t in stored.topics.values()} == set(replay.PLAYABLE.values())


def _story_verdicts(c, play):
    """
    Run ``play(on_publish)`` (a replay of the story into cage ``c``).

    Wait for the verdict of the final phase; the ``(verdict, time received)`` pairs of the bag's
    stamps, and the replay's result.
    """
    published: dict[int, float] = {}

    def on_publish(topic, msg):
        if topic == c.joint_topic:
            published[stamp_to_ns(msg.header.stamp)] = time.monotonic()

    result = play(on_publish)
    final_start = make_bags.BASE_TIME_NS + int(make_bags.TIMELINE[-1].start * 1e9)
    c.verdicts.wait_for(
        lambda ms: any(final_start <= stamp_to_ns(m.header.stamp) < END_NS for m in ms),
        30,
        "a verdict for the bag's final phase",
    )
    pairs = [(m, t) for m, t in zip(c.verdicts.snapshot(), list(c.verdicts.times))
             if make_bags.BASE_TIME_NS <= stamp_to_ns(m.header.stamp) < END_NS]
    return pairs, published, result


def _check_story(what: str, c, pairs, published) -> None:
    """
    Every verdict stamped in a hold phase is that phase's answer, each hold has one.

    And ~/free_components follows the verdicts.
    """
    verdicts = [m for m, _ in pairs]
    by_phase: dict[str, list] = {label: [] for label in HOLDS}
    for m in verdicts:
        phase = make_bags.phase_of_stamp(stamp_to_ns(m.header.stamp))
        if phase.hold:
            by_phase[phase.label].append((m.verdict, m.free_components))
    wrong = {label: got for label, got in by_phase.items()
             if not got or any(v != EXPECTED[label] for v in got)}
    assert not wrong, f'{what}: unexpected answers in hold phases {wrong} (expected {EXPECTED})'
    sequence = [by_phase[label][-1] for label in HOLDS]
    assert sequence == [EXPECTED[label] for label in HOLDS]
    # ~/free_components follows the verdicts (same values, same order)
    counts = [m.data for m in c.components.snapshot()]
    dedup = lambda xs: [x for i, x in enumerate(xs) if i == 0 or xs[i - 1] != x]  # noqa: E731
    assert dedup(counts)[-len(dedup([m.free_components for m in verdicts])):] == \
        dedup([m.free_components for m in verdicts])
    latencies = [t - published[stamp_to_ns(m.header.stamp)] for m, t in pairs
                 if stamp_to_ns(m.header.stamp) in published]
    print(f'\n{what}: {len(verdicts)} verdicts, latency from joint state to verdict: median '
          f'{statistics.median(latencies):.2f} s, max {max(latencies):.2f} s')


@pytest.mark.parametrize('storage', make_bags.STORAGES)
def test_replay_sequence_of_verdicts_and_free_components(storage):
    with graph() as g:
        helper = g.helper('replay_player')
        c = Cage(g, helper, 'cage_node')  # the bag's object pose is on /cage_node/object_pose
        try:
            assert c.call(c.request(joints=CLOSED)).success  # warm the engine's worker pool
            # at the recorded rate every hold phase lasts 1 s or more of wall time: time enough
            # for the node to answer its first state even on a loaded machine
            pairs, published, stats = _story_verdicts(c, lambda on_publish: replay.play(
                helper, bag(storage), rate=1.0, remaps={'/joint_states': c.joint_topic},
                on_publish=on_publish))
            assert stats.published == {c.joint_topic: 105, '/cage_node/object_pose': 105}
        finally:
            c.close()
    _check_story(storage, c, pairs, published)


def test_replay_command_line_plays_into_a_node():
    """`cage-ros replay BAG --rate 4 --remap …` as its own process, into an in-process node."""
    with graph() as g:
        helper = g.helper('replay_cli_test')
        c = Cage(g, helper, 'cage_node')
        try:
            cmd = [sys.executable, '-m', 'cage_ros.tools.cli', 'replay', str(bag('mcap')),
                   '--rate', '4',
                   '--remap', f'/joint_states:={c.joint_topic}']
            env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
            done = subprocess.run(cmd, capture_output=True, text=True, timeout=60, env=env)
            assert done.returncode == 0, done.stderr
            assert 'played 210 messages' in done.stderr, done.stderr
            final_start = make_bags.BASE_TIME_NS + int(make_bags.TIMELINE[-1].start * 1e9)
            # verdicts for the bag's last phase (not the node's own "waiting" verdict, stamped now)
            last = c.verdicts.wait_for(
                lambda ms: [m for m in ms if final_start <= stamp_to_ns(m.header.stamp) < END_NS],
                30,
                "the verdict for the bag's final (open) posture")[-1]
            assert last.verdict == ESCAPES and last.free_components == 1
            assert c.node.stats().object_poses_accepted > 0
        finally:
            c.close()


def _write_bag(path: Path, topic: str, msgtype: str, payloads: list[bytes]):
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import get_typestore, Stores

    ts = get_typestore(Stores.ROS2_JAZZY)
    with Writer(path, version=9) as w:
        conn = w.add_connection(topic, msgtype, typestore=ts)
        for i, data in enumerate(payloads):
            w.write(conn, 1_000_000_000 + i * 1000, data)


def test_replay_errors_are_clear(tmp_path, capsys):
    from rosbags.typesys import get_typestore, Stores

    ts = get_typestore(Stores.ROS2_JAZZY)
    chatter = tmp_path / 'chatter'
    String = ts.types['std_msgs/msg/String']
    _write_bag(chatter, '/chatter', 'std_msgs/msg/String',
               [ts.serialize_cdr(String(data='hi'), 'std_msgs/msg/String')])
    with pytest.raises(replay.BagError,
                       match=r'no joint_states topic .*its topics: /chatter '
                             r'\(std_msgs/msg/String\)'):
        replay.inspect_bag(chatter)
    with pytest.raises(replay.BagError, match='bag not found'):
        replay.inspect_bag(tmp_path / 'nothing_here')
    (tmp_path / 'empty_dir').mkdir()
    with pytest.raises(replay.BagError, match='is not a rosbag2 bag'):
        replay.inspect_bag(tmp_path / 'empty_dir')

    # damaged storage: a truncated MCAP file, a corrupted sqlite3 database
    import shutil

    for storage, damage in (('mcap', 'truncate'), ('sqlite3', 'overwrite')):
        copy = tmp_path / f'damaged_{storage}'
        shutil.copytree(bag(storage), copy)
        data = next(f for f in copy.iterdir() if f.suffix in ('.mcap', '.db3'))
        size = data.stat().st_size
        with open(data, 'r+b') as f:
            if damage == 'truncate':
                f.truncate(size // 2)
            else:
                f.seek(size // 2)
                f.write(b'\xff' * 20000)
        assert cli_main(['replay', str(copy)]) == 2
        err = capsys.readouterr().err
        assert f'cage-ros replay: error: cannot read bag {copy}' in err, err

    assert cli_main(['replay', str(bag('mcap')), '--rate', '0']) == 2
    assert '--rate must be a finite number > 0' in capsys.readouterr().err
    assert cli_main(['replay', str(chatter)]) == 2
    assert 'no joint_states topic' in capsys.readouterr().err


def test_replay_joint_name_options(capsys):
    from cage_ros.tools.cli import build_parser

    args = build_parser().parse_args(['replay', 'x', '--rename', 'q0:=a', '--joint-prefix',
                                      'right_:=left_'])
    assert replay.names_from_args(args).apply(['q0', 'right_j', 'k']) == ['a', 'left_j', 'k']
    for option, words in ((['--rename', 'q0'], "rename must be FROM:=TO, got 'q0'"),
                          (['--joint-prefix', 'right_'], 'joint prefix must be STRIP:=ADD'),
                          (['--rename-file', '/nonexistent/names.yaml'], 'rename file not found')):
        assert cli_main(['replay', str(bag('mcap')), *option]) == 2
        err = capsys.readouterr().err
        assert (
            err.startswith('cage-ros replay: error: ') and words in err and err.count('\n') == 1
        ), err


def test_replay_refuses_undecodable_messages(tmp_path):
    bad = tmp_path / 'garbage'
    _write_bag(bad, '/joint_states', 'sensor_msgs/msg/JointState',
               [b'\x00\x01\x00\x00' + b'\xff' * 40])
    with graph() as g:
        node = g.helper('replay_garbage')
        with pytest.raises(replay.BagError,
                           match=r'cannot be decoded as sensor_msgs/msg/JointState'):
            replay.play(node, bad, wait_for_subscribers=0.0)


# ---------------------------------------------------------------------- real recordings (issue 17)

VERSIONS = (5, 8, 9)
REC = make_bags.RECORDING_JOINT_TOPIC


def _recording(tmp_path, storage: str, version: int) -> Path:
    path = tmp_path / f'recording_{storage}_v{version}'
    make_bags.write_recording(path, storage, version)
    return path


def _renames_file(tmp_path) -> Path:
    path = tmp_path / 'servo_q_names.yaml'
    make_bags.write_renames(path)
    return path


def test_stored_recording_and_rename_file_match_their_generator(tmp_path):
    from rosbags.rosbag2 import Reader

    stored = make_bags.OUT_DIR / make_bags.RECORDING_NAME
    fresh = _recording(tmp_path, 'sqlite3', 5)
    with Reader(stored) as a, Reader(fresh) as b:
        assert [(c.topic, t, bytes(d)) for c, t, d in a.messages()] == \
            [(c.topic, t, bytes(d)) for c, t,
             d in b.messages()], 'regenerate with scripts/make_bags.py'
    assert (make_bags.OUT_DIR / make_bags.RECORDING_RENAMES_FILE).read_text() == \
        _renames_file(tmp_path).read_text()


@pytest.mark.parametrize('version', VERSIONS)
@pytest.mark.parametrize('storage', make_bags.STORAGES)
def test_recordings_are_written_as_ros_writes_them(tmp_path, storage, version):
    import sqlite3

    path = _recording(tmp_path, storage, version)
    info = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == version and info['storage_identifier'] == storage
    topics = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    assert topics[REC]['topic_metadata']['type'] == 'sensor_msgs/msg/JointState'
    assert topics[REC]['message_count'] == 106
    assert isinstance(topics[REC]['topic_metadata']['offered_qos_profiles'],
                      list if version >= 9 else str)
    if version == 5:  # as Humble writes it: no custom_data, ros_distro, type hashes
        assert not {'custom_data', 'ros_distro'} & info.keys()
        assert all('type_description_hash' not in t['topic_metadata'] for t in topics.values())
        if storage == 'sqlite3':
            db = sqlite3.connect(path / info['relative_file_paths'][0])
            try:
                tables = {r[0] for r in db.execute('SELECT name FROM sqlite_master WHERE '
                                                   "type='table'")}
                columns = {r[1] for r in db.execute('PRAGMA table_info(topics)')}
                assert (
                    'message_definitions' not in tables and 'type_description_hash' not in columns
                )
                assert db.execute('SELECT schema_version FROM schema').fetchone()[0] == 3
            finally:
                db.close()


def test_a_recording_is_chosen_by_full_topic_names_and_nothing_is_guessed(tmp_path):
    path = _recording(tmp_path, 'mcap', 9)
    with pytest.raises(replay.BagError, match=(
            r'has no joint_states topic, but one sensor_msgs/msg/JointState topic: '
            r'/servo/out/state '
            r'\(106 messages\); play it with --joint-states-topic /servo/out/state \(published on '
            r'joint_states\) or --remap /servo/out/state:=joint_states')):
        replay.plan_bag(path)
    plan = replay.plan_bag(path, replay.parse_remaps([f'{REC}:=joint_states']))
    assert [(t.topic, t.out_topic) for t in plan.tracks] == \
        [('/cage_node/object_pose', '/cage_node/object_pose'), (REC, 'joint_states')]
    skipped = {s.topic: s.reason for s in plan.skipped}
    assert (
        skipped[make_bags.ODOMETRY_TOPIC]
        == "type not decodable here (no Python message package 'px4_msgs')"
    )
    assert skipped['/chatter'].startswith('not selected')
    # --joint-states-topic: published on joint_states; without the leading slash too
    plan = replay.plan_bag(path, joint_states_topic='servo/out/state')
    assert [(t.topic,
             t.out_topic) for t in plan.tracks if t.is_joint_states] == [(REC, 'joint_states')]
    with pytest.raises(replay.BagError,
                       match=r'--joint-states-topic /chatter: /chatter is of type '
                             r'std_msgs/msg/String'):
        replay.plan_bag(path, joint_states_topic='/chatter')
    with pytest.raises(replay.BagError,
                       match=r'--joint-states-topic /nope: .* has no topic /nope .*: '
                             r'/servo/out/state\)'):
        replay.plan_bag(path, joint_states_topic='/nope')
    with pytest.raises(replay.BagError,
                       match=r'--remap /servo/state:=joint_states: .* has no topic /servo/state'):
        replay.plan_bag(path, replay.parse_remaps(['/servo/state:=joint_states']))
    with pytest.raises(replay.BagError,
                       match=r'topic /fmu/out/vehicle_odometry is selected but its type not '
                             r'decodable'):
        replay.plan_bag(path,
                        replay.parse_remaps([f'{REC}:=joint_states',
                                             f'{make_bags.ODOMETRY_TOPIC}:=odom']))


def test_two_joint_state_topics_are_named_not_guessed(tmp_path):
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import get_typestore, Stores

    ts = get_typestore(Stores.ROS2_JAZZY)
    path = tmp_path / 'two'
    with Writer(path, version=9) as w:
        for topic in ('/left/state', '/right/state'):
            w.add_connection(topic, 'sensor_msgs/msg/JointState', typestore=ts)
    with pytest.raises(replay.BagError,
                       match=r'but 2 sensor_msgs/msg/JointState topics: /left/state \(0 '
                             r'messages\), '
                             r'/right/state \(0 messages\); choose one with --joint-states-topic'):
        replay.plan_bag(path)


def _report_line(lines, start):
    found = [line for line in lines if line.strip().startswith(start)]
    assert found, f'no report line starting {start!r} in:\n' + '\n'.join(lines)
    return found[0].strip()


@pytest.mark.parametrize('version', VERSIONS)
@pytest.mark.parametrize('storage', make_bags.STORAGES)
def test_replayed_recording_gives_the_verdict_sequence(tmp_path, storage, version):
    """
    A recording with the joint states on /servo/out/state named q0…q31.

    Replayed into the node with a remap and a rename table: the story's verdicts, and a report that
    counts what was played, skipped and refused (the one late joint state).
    """
    path = _recording(tmp_path, storage, version)
    names = build_map(rename_file=_renames_file(tmp_path))
    with graph() as g:
        helper = g.helper('recording_player')
        c = Cage(g, helper, 'cage_node')
        try:
            assert c.call(c.request(joints=CLOSED)).success  # warm the engine's worker pool
            pairs, published, report = _story_verdicts(c, lambda on_publish: replay.replay(
                helper, path, rate=1.0, remaps=replay.parse_remaps([f'{REC}:={c.joint_topic}']),
                names=names, on_publish=on_publish))
            final_pose = c.node.object_pose()[0]
        finally:
            c.close()
    _check_story(f'{storage} v{version}', c, pairs, published)
    assert not report.error and not report.stats.interrupted
    assert report.stats.played == {REC: 106, '/cage_node/object_pose': 105}
    lines = replay.format_report(report)
    assert _report_line(lines,
                        f'played  {REC} -> {c.joint_topic}: 106 of 106 messages (names: renames '
                        'q0:=finger0_joint1')
    assert _report_line(lines,
                        'skipped /fmu/out/vehicle_odometry (px4_msgs/msg/VehicleOdometry, 21 '
                        'messages): '
                        'type not decodable here')
    assert _report_line(lines, 'skipped /chatter (std_msgs/msg/String, 6 messages): not selected')
    (intake,) = report.intake
    assert intake.node.fqn == '/cage_node' and intake.baseline
    _check_intake(intake.counts, lines)
    assert 'late (out-of-order) message' in intake.last_refusal
    (restored,) = report.restored
    assert restored.ok and restored.node.fqn == '/cage_node', restored
    assert list(final_pose) == pytest.approx([0.0, 0.0, 0.015])


def _check_intake(counts: dict, lines: list[str]) -> None:
    """
    Check the node's counts of the recording's 106 joint states, as the report gives them.

    The late one (the last message, so never pushed out of the node's best-effort queue) refused,
    the others accepted — but for any the queue dropped, which the report counts too.
    """
    accepted, refused = counts['joint_states_accepted'], counts['joint_states_refused']
    assert refused == counts['joint_states_late'] == 1 and counts['joint_states_ignored'] == 0, (
        lines
    )
    # joint_states is best effort: how many the node's queue drops depends on how busy the
    # process is (in the full suite, earlier tests' computations may still run); the report's
    # accounting below is the contract, the floor only says the node took in most of them
    assert 60 <= accepted <= 105, lines
    line = _report_line(lines,
                        f'node /cage_node took joint states: accepted {accepted}, refused 1, late '
                        '1, ignored 0')
    assert 'object poses: accepted' in line
    if accepted < 105:
        assert _report_line(lines,
                            f'{105 - accepted} of the 106 joint states played were not counted by '
                            'the node')


def test_replay_command_line_with_a_recording():
    """The stored Humble-style recording, as a user replays it: one command, a report."""
    rec = make_bags.OUT_DIR / make_bags.RECORDING_NAME
    renames = make_bags.OUT_DIR / make_bags.RECORDING_RENAMES_FILE
    with graph() as g:
        helper = g.helper('recording_cli_test')
        c = Cage(g, helper, 'cage_node')
        try:
            cmd = [sys.executable, '-m', 'cage_ros.tools.cli', 'replay', str(rec), '--rate', '4',
                   '--remap', f'{REC}:={c.joint_topic}', '--rename-file', str(renames)]
            env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
            done = subprocess.run(cmd, capture_output=True, text=True, timeout=90, env=env)
            assert done.returncode == 0, done.stderr
            lines = done.stderr.splitlines()
            assert 'played 211 messages' in done.stderr, done.stderr
            assert _report_line(lines, 'skipped /fmu/out/vehicle_odometry')
            accepted = int(_report_line(lines, 'node /cage_node took joint states: accepted ')
                           .split('accepted ', 1)[1].split(',', 1)[0])
            _check_intake({'joint_states_accepted': accepted, 'joint_states_refused': 1,
                           'joint_states_late': 1, 'joint_states_ignored': 0}, lines)
            assert _report_line(lines, 'last refusal: joint_states: stamp')
            seen = _report_line(lines, 'its verdicts: ')  # the node's verdicts, as they arrived
            assert 'CAGED' in seen and 'ESCAPES' in seen, seen
            assert _report_line(lines, 'verdict /cage_node: t=')
            assert _report_line(lines, 'object pose of /cage_node put back to its parameters: '
                                       'object_position [0, 0, 0.015] m')
            final_start = make_bags.BASE_TIME_NS + int(make_bags.TIMELINE[-1].start * 1e9)
            last = c.verdicts.wait_for(
                lambda ms: [m for m in ms if final_start <= stamp_to_ns(m.header.stamp) < END_NS],
                30,
                "the verdict for the recording's final (open) posture")[-1]
            assert last.verdict == ESCAPES and last.free_components == 1
        finally:
            c.close()


def test_unmapped_names_are_reported_by_the_node_and_in_the_report(tmp_path):
    """
    Without the rename table the node takes none of the q names.

    The report says the node ignored them and quotes its warning (once, with the closest names).
    """
    path = _recording(tmp_path, 'sqlite3', 9)
    with graph() as g:
        helper = g.helper('unmapped_player')
        c = Cage(g, helper, 'cage_node')
        try:
            report = replay.replay(helper, path, rate=20.0,
                                   remaps=replay.parse_remaps([f'{REC}:={c.joint_topic}']))
        finally:
            c.close()
    (intake,) = report.intake
    assert (
        intake.counts['joint_states_accepted'] == 0 and intake.counts['joint_states_ignored'] > 0
    )
    said = [w for w in intake.warnings if 'joint name(s) not of the hand' in w]
    assert len(said) == 1, intake.warnings
    assert said[0].count('q0 (closest:') == 1 and 'joint_renames' in said[0]


@pytest.mark.parametrize('signame', ['SIGINT', 'SIGTERM'])
def test_an_interrupted_replay_puts_the_object_back(signame):
    """
    Issue 15, item 8.

    Interrupted while the bag holds the cube above the hand (z = 0.06 m), `cage-ros replay` reports
    and puts the node's object back to its parameters on the way out.
    """
    import signal

    with graph() as g:
        helper = g.helper('interrupted_replay_test')
        c = Cage(g, helper, 'cage_node')
        try:
            cmd = [sys.executable, '-m', 'cage_ros.tools.cli', 'replay', str(bag('mcap'))]
            env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
            # a test run started in the background of a non-interactive shell ignores SIGINT,
            # and a child would inherit that: the replay gets the default disposition, as
            # when it is started from a terminal
            proc = subprocess.Popen(cmd + ['--remap', f'/joint_states:={c.joint_topic}'], env=env,
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                    preexec_fn=lambda: signal.signal(signal.SIGINT,
                                                                     signal.SIG_DFL))
            try:
                wait_until(lambda: c.node.object_pose()[0][2] == pytest.approx(make_bags.ABOVE_Z),
                           30,
                           "the bag's lifted cube to reach the node")
                proc.send_signal(getattr(signal, signame))
                _out, err = proc.communicate(timeout=30)
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.communicate()
            assert proc.returncode == 130, err
            assert 'interrupted' in err and 'object pose of /cage_node put back' in err, err
            assert list(c.node.object_pose()[0]) == pytest.approx([0.0, 0.0, 0.015])
            assert 'node /cage_node took joint states: accepted' in err, err
        finally:
            c.close()


def test_setting_object_position_puts_the_object_back():
    """The documented way back without a replay: set object_position (to its value, or any)."""
    from geometry_msgs.msg import PoseStamped
    from rclpy.parameter import Parameter

    with graph() as g:
        helper = g.helper('pose_back_test')
        c = Cage(g, helper, 'cage_node')
        try:
            pose = PoseStamped()
            pose.pose.position.z, pose.pose.orientation.w = 0.06, 1.0
            c.pose_pub.publish(pose)
            wait_until(lambda: c.node.object_pose()[0][2] == pytest.approx(0.06), 10,
                       'the pose to arrive')
            value = c.node.get_parameter('object_position').value
            assert c.node.set_parameters([Parameter('object_position', value=value)])[0].successful
            assert list(c.node.object_pose()[0]) == pytest.approx([0.0, 0.0, 0.015])
        finally:
            c.close()
