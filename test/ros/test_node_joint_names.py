"""
cage_node's joint-name mapping parameters.

Joint_renames, joint_renames_file, joint_strip_prefix, joint_add_prefix (the mapping itself:
test_joint_names.py).
"""

from __future__ import annotations

from node_harness import (  # noqa: F401
    CLOSED,
    joint_state,
    PAPER_JOINTS,
    Recorder,
    reliable,
    watchdog,
)
import pytest

pytest.importorskip('rclpy')
from cage_ros_interfaces.msg import CageVerdict  # noqa: E402, I100
from rcl_interfaces.msg import Log  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

Q = {j: f'q{i}' for i, j in enumerate(PAPER_JOINTS)}  # finger0_joint1 -> q0 …


@pytest.fixture
def rename_file(tmp_path):
    path = tmp_path / 'names.yaml'
    path.write_text(''.join(f'{q}: {j}\n' for j, q in Q.items()))
    return path


def test_a_rename_file_maps_driver_names_onto_the_hand(make_cage, rename_file):
    c = make_cage(joint_renames_file=str(rename_file))
    stamp = c.publish({Q[j]: q for j, q in CLOSED.items()})
    v = c.verdict_for(stamp)
    assert v.verdict == CageVerdict.CAGED, v.detail
    assert c.node.joint_positions() == pytest.approx(CLOSED)


def test_rename_items_and_prefixes_at_the_intake(make_cage):
    c = make_cage(joint_renames='q0:=finger0_joint1, q1:=finger0_joint2',
                  joint_strip_prefix='right_hand_')
    msg = joint_state({'q0': 0.1, 'q1': 0.2, 'right_hand_finger1_joint1': 0.3, 'arm_joint': 1.0})
    assert c.node.take_joint_state(msg)[0] == 'accepted'
    assert c.node.joint_positions() == pytest.approx(
        {'finger0_joint1': 0.1, 'finger0_joint2': 0.2, 'finger1_joint1': 0.3})
    # a name the table produces, also in the message under its own name: refused, state kept
    outcome, reason = c.node.take_joint_state(joint_state({'q0': 0.5, 'finger0_joint1': 0.6}))
    assert (
        outcome == 'refused' and "'q0' and 'finger0_joint1' both become 'finger0_joint1'" in reason
    )
    assert c.node.joint_positions()['finger0_joint1'] == pytest.approx(0.1)
    # set at run time: a prefix added to every name
    assert c.node.set_parameters([Parameter('joint_renames', value=''),
                                  Parameter('joint_strip_prefix', value='hand/'),
                                  Parameter('joint_add_prefix', value='')])[0].successful
    assert c.node.take_joint_state(joint_state({'hand/finger2_joint1': 0.4}))[0] == 'accepted'
    assert c.node.joint_positions()['finger2_joint1'] == pytest.approx(0.4)


def test_unknown_names_are_reported_once_with_the_closest_joints(make_cage, helper):
    c = make_cage(joint_renames='q0:=finger0_joint1')
    logs = Recorder(helper, Log, '/rosout', reliable(100))
    try:
        for _ in range(3):
            c.node.take_joint_state(joint_state({'q0': 0.1, 'finger0_joint_2': 0.2}))
        said = logs.wait_for(
            lambda ms: [m for m in ms if m.name == c.name and 'not of the hand' in m.msg], 10,
            'the unknown-names warning')
        assert len(said) == 1 and said[0].level == Log.WARN
        assert (
            'finger0_joint_2 (closest: finger0_joint2' in said[0].msg
            and 'joint_renames' in said[0].msg
        )
        # the mapping changed: the names are reported again (once)
        assert c.node.set_parameters([Parameter('joint_add_prefix', value='')])[0].successful
        c.node.take_joint_state(joint_state({'finger0_joint_2': 0.2}))
        logs.wait_for(
            lambda ms: (
                len([m for m in ms if m.name == c.name and 'not of the hand' in m.msg]) == 1
            ),
            1,
            'no second report for an unchanged mapping',
        )
        assert c.node.set_parameters([Parameter('joint_renames',
                                                value='q1:=finger0_joint2')])[0].successful
        c.node.take_joint_state(joint_state({'finger0_joint_2': 0.2}))
        logs.wait_for(
            lambda ms: (
                len([m for m in ms if m.name == c.name and 'not of the hand' in m.msg]) == 2
            ),
            10,
            'the report after the mapping changed',
        )
    finally:
        helper.destroy_subscription(logs.sub)


def test_bad_mapping_parameters_are_refused_with_the_reason(make_cage, tmp_path):
    c = make_cage()
    before = c.node.config.names
    for name, value, words in (
            ('joint_renames', 'q0:=a q1:=a', "'q0' and 'q1' both rename to 'a'"),
            ('joint_renames', 'q0=a', 'must be FROM:=TO'),
            ('joint_renames_file', str(tmp_path / 'missing.yaml'), 'rename file not found'),
            ('joint_strip_prefix', 'a b', 'white space')):
        (result,) = c.node.set_parameters([Parameter(name, value=value)])
        assert not result.successful and words in result.reason, (name, result.reason)
        assert c.node.get_parameter(name).value == ''
    assert c.node.config.names == before
    described = c.node.describe_parameter('joint_renames')
    assert 'FROM:=TO' in described.description and 'joint_renames_file' in described.description
