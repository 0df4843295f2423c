"""
`cage-ros pose` and `cage-ros verdict` (issue 15): the README's first five minutes.

`cage-ros pose paper-closed` runs as its own process and puts the paper hand's posture on an
in-process node's joint_states; `cage-ros verdict` (another process) prints the latched
verdict, which must then be CAGED; the open posture makes it ESCAPES.  `--yaml` prints the
JointState that `ros2 topic pub` takes.
"""

from __future__ import annotations

import os
import subprocess
import sys

from node_harness import Cage, CLOSED, graph, OPEN, PAPER_JOINTS, watchdog  # noqa: F401 (autouse)
import pytest
import yaml

pytest.importorskip('rclpy')

from cage_ros.ros.call_cli import fill_message, parse_yaml  # noqa: E402, I100
from cage_ros.ros.topic_cli import posture, POSTURES  # noqa: E402


def run_cli(*args, timeout=60):
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    return subprocess.run([sys.executable, '-m', 'cage_ros.tools.cli', *args], capture_output=True,
                          text=True, timeout=timeout, env=env)


def test_postures_are_the_paper_hands():
    assert posture('paper-closed') == CLOSED and posture('paper-open') == OPEN
    half = posture('paper-half')
    assert list(half) == list(PAPER_JOINTS) and all(
        half[j] == pytest.approx(CLOSED[j] / 2) for j in half
    )
    with pytest.raises(ValueError, match="unknown posture 'fist'; the postures are: paper-closed"):
        posture('fist')
    assert set(POSTURES) == {'paper-closed', 'paper-half', 'paper-open'}


def test_pose_yaml_is_a_joint_state_for_ros2_topic_pub():
    from sensor_msgs.msg import JointState

    done = run_cli('pose', 'paper-closed', '--yaml')
    assert done.returncode == 0, done.stderr
    assert len(done.stdout.strip().splitlines()) == 1, 'one line: a shell argument'
    msg = fill_message(JointState(), parse_yaml(done.stdout))
    assert dict(zip(msg.name, msg.position)) == CLOSED


def test_pose_and_verdict_against_a_node():
    with graph() as g:
        helper = g.helper('topic_cli_test')
        c = Cage(g, helper, 'cage_topic_cli')
        try:
            done = run_cli('verdict', '/cage_topic_cli/verdict', '--timeout', '20')
            assert done.returncode == 0, done.stderr
            first = yaml.safe_load(done.stdout.split('---')[0])
            assert first['verdict'] == 0 and first['detail'] == 'waiting for joint_states'
            assert '# UNKNOWN' in done.stdout
            for name, expected, label in (('paper-closed', 1, 'CAGED'),
                                          ('paper-open', 2, 'ESCAPES')):
                n = c.node.stats().computations
                done = run_cli('pose', name, '--topic', c.joint_topic)
                assert done.returncode == 0, done.stderr
                assert (
                    f'published {name} (32 joints) on {c.joint_topic}: 10 messages' in done.stdout
                )
                c.wait_stats(lambda s, n=n: s.computations > n, 30, f'the verdict for {name}')
                assert c.node.joint_positions() == posture(name)
                done = run_cli('verdict', '/cage_topic_cli/verdict')
                assert done.returncode == 0, done.stderr
                got = yaml.safe_load(done.stdout.split('---')[0])
                assert got['verdict'] == expected and f'# {label}' in done.stdout, done.stdout
        finally:
            c.close()


def test_pose_and_verdict_errors():
    done = run_cli('pose', 'paper-closed', '--topic', '/nobody_listens', '--wait', '0.5')
    assert (
        done.returncode == 4 and 'no subscriber on /nobody_listens within 0.5 s' in done.stderr
    ), done.stderr
    done = run_cli('pose', 'paper-closed', '--rate', '0')
    assert done.returncode == 2 and '--rate must be a finite number > 0, got 0.0' in done.stderr
    done = run_cli('verdict', '/nobody/verdict', '--timeout', '0.5')
    assert done.returncode == 4 and 'no verdict on /nobody/verdict within 0.5 s' in done.stderr, (
        done.stderr
    )
    done = run_cli('pose', 'fist')
    assert done.returncode == 2 and "invalid choice: 'fist'" in done.stderr
