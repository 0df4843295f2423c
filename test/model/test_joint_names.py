"""
cage_ros.model.joint_names.

The joint-name mapping (ROS-free; no rclpy here) and its use in scene files.
"""

from __future__ import annotations

from cage_ros.model import joint_names as jn
from cage_ros.model.hand import Hand
from cage_ros.model.joint_names import build_map, JointNameError
import pytest

PAPER_JOINTS = Hand.paper().joint_names


def test_rename_items_and_the_prefix_rule():
    m = build_map(['q0:=finger0_joint1', 'q1:=finger0_joint2'], strip_prefix='right_hand_')
    assert m.apply(['q0', 'q1', 'right_hand_finger1_joint1', 'arm_joint1']) == \
        ['finger0_joint1', 'finger0_joint2', 'finger1_joint1', 'arm_joint1']
    # add a prefix to every name; replace one prefix by another (names without it untouched)
    assert build_map(add_prefix='left_').apply(['a', 'b']) == ['left_a', 'left_b']
    assert build_map(strip_prefix='r_', add_prefix='l_').apply(['r_a', 'x_b']) == ['l_a', 'x_b']
    # a renamed name does not go through the prefix rule; the table is applied once, not chained
    m = build_map(['a:=b', 'b:=c'], add_prefix='p_')
    assert m.apply(['a', 'b', 'd']) == ['b', 'c', 'p_d']


def test_identity_map_returns_the_names_as_given():
    names = ('a', 'b')
    assert build_map().is_identity and build_map().apply(names) is names
    assert build_map(strip_prefix='x_', add_prefix='x_').is_identity
    assert build_map(['a:=a']).is_identity  # renaming a name to itself is no rename
    assert not build_map(['a:=b']).is_identity


def test_items_override_the_file_and_bad_tables_are_refused(tmp_path):
    f = tmp_path / 'names.yaml'
    f.write_text('# driver names\nq0: finger0_joint1\nq1: finger0_joint2\n')
    m = build_map(['q1:=finger1_joint1'], rename_file=f)
    assert m.apply(['q0', 'q1']) == ['finger0_joint1', 'finger1_joint1']
    with pytest.raises(JointNameError, match="'q0' and 'q1' both rename to 'j'"):
        build_map(['q0:=j', 'q1:=j'])
    with pytest.raises(JointNameError, match="'q0' is renamed twice"):
        build_map(['q0:=a', 'q0:=b'])
    with pytest.raises(JointNameError, match='must be FROM:=TO'):
        build_map(['q0=finger0_joint1'])
    with pytest.raises(JointNameError, match='recorded name .* is empty'):
        build_map([':=finger0_joint1'])
    with pytest.raises(JointNameError, match='white space'):
        jn.parse_prefix('a b:=')
    with pytest.raises(JointNameError, match='rename file not found'):
        build_map(rename_file=tmp_path / 'missing.yaml')
    bad = tmp_path / 'list.yaml'
    bad.write_text('- q0\n- q1\n')
    with pytest.raises(JointNameError, match='must be a mapping'):
        build_map(rename_file=bad)
    bad.write_text('q0: [1, 2]\n')
    with pytest.raises(JointNameError, match="target of 'q0' must be a string"):
        build_map(rename_file=bad)
    bad.write_text('a: &x j\nb: *x\n')
    with pytest.raises(JointNameError, match='aliases are not allowed'):
        build_map(rename_file=bad)
    assert '\n' not in str(pytest.raises(JointNameError, build_map, ['x\ny:=z']).value)


def test_prefix_items_and_string_parameters():
    assert jn.parse_prefix('right_hand_:=') == ('right_hand_', '')
    assert jn.parse_prefix(':=left_') == ('', 'left_')
    assert jn.split_items('q0:=a, q1:=b  q2:=c') == ['q0:=a', 'q1:=b', 'q2:=c']
    assert jn.split_items('') == []


def test_two_names_that_become_one_are_refused_when_applied():
    m = build_map(['q0:=finger0_joint1'])
    with pytest.raises(JointNameError,
                       match="'q0' and 'finger0_joint1' both become 'finger0_joint1'"):
        m.apply(['q0', 'finger0_joint1'])
    # a message that already names a joint twice is left for the intake to refuse, as before
    assert m.apply(['a', 'a']) == ['a', 'a']


def test_unknown_names_are_reported_once_with_the_closest_matches():
    seen = jn.UnknownNames()
    text = seen.report(['finger0_joint_1', 'q7'], PAPER_JOINTS)
    assert text.startswith('2 joint name(s) not of the hand')
    assert 'finger0_joint_1 (closest: finger0_joint1' in text and 'q7 (closest: none)' in text
    assert seen.report(['q7', 'finger0_joint_1'], PAPER_JOINTS) is None  # once
    assert seen.report(['q8'], PAPER_JOINTS).startswith('1 joint name(s)')
    seen.clear()
    assert seen.report(['q7'], PAPER_JOINTS) is not None
    # memory stays bounded under a stream of ever-new names
    small = jn.UnknownNames(limit=3)
    assert small.new(['a', 'b', 'c', 'd']) == ['a', 'b', 'c'] and small.new(['e']) == []


def test_describe():
    assert build_map().describe() == 'no joint-name mapping'
    d = build_map([f'q{i}:=j{i}' for i in range(5)], strip_prefix='r_').describe()
    assert d == "renames q0:=j0, q1:=j1, q2:=j2, … (5 in all); prefix 'r_' -> ''"


# ----------------------------------------------------------------------------- scene files


def _scene(joints: dict, joint_names: dict | None = None):
    from cage_ros.model.scene import parse_scene

    data = {'joints': joints, 'object': {'type': 'box', 'dimensions': [0.02, 0.02, 0.02]},
            'pose': {'position': [0.0, 0.0, 0.015]}}
    if joint_names is not None:
        data['joint_names'] = joint_names
    return data, parse_scene


def test_scene_files_map_joint_names(tmp_path):
    from cage_ros.model.scene import load_scene, SceneError

    (tmp_path / 'names.yaml').write_text('q0: finger0_joint1\n')
    (tmp_path / 'scene.yaml').write_text(
        'joints: {q0: 0.5, right_finger0_joint2: 0.25}\n'
        'joint_names: {renames_file: names.yaml, strip_prefix: right_}\n'
        'object: {type: box, dimensions: [0.02, 0.02, 0.02]}\n'
        'pose: {position: [0.0, 0.0, 0.015]}\n')
    scene = load_scene(tmp_path / 'scene.yaml')  # the rename file is found next to the scene
    assert scene.joints == {'finger0_joint1': 0.5, 'finger0_joint2': 0.25}

    data, parse = _scene({'q0': 0.5}, {'renames': {'q0': 'finger0_joint1'}})
    assert parse(data).joints == {'finger0_joint1': 0.5}
    data, parse = _scene({'finger0_joint_1': 0.5})
    with pytest.raises(SceneError,
                       match=r'unknown joint\(s\) .*finger0_joint_1 \(closest: finger0_joint1'):
        parse(data)
    data, parse = _scene({'q0': 0.5}, {'renamez': {}})
    with pytest.raises(SceneError, match="unknown key.*'joint_names'.*renamez"):
        parse(data)
    data, parse = _scene({'q0': 0.5, 'q1': 0.1}, {'renames': {'q0': 'j', 'q1': 'j'}})
    with pytest.raises(SceneError,
                       match="'joint_names': rename: 'q0' and 'q1' both rename to 'j'"):
        parse(data)
