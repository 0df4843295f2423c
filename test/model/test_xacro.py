"""
xacro hands (cage_ros.model.description).

Arguments, $(find) through the package lookup, includes, and the errors `cage-ros check` gives for
them.
"""

import json
from pathlib import Path
import subprocess
import sys

from cage_ros.model.description import (
    DescriptionError,
    expand_xacro,
    hand_from_parameters,
    load_hand,
    parse_xacro_args,
)
from cage_ros.model.packages import PackageResolver
import numpy as np
import pytest

pytest.importorskip('xacro', reason='xacro is in requirements.in; `make setup` installs it')

PKG = Path(__file__).resolve().parents[1] / 'data' / 'xacro_test_hand'
XACRO = PKG / 'urdf' / 'hand.urdf.xacro'


def resolver(**explicit):
    return PackageResolver(explicit, ament_prefix_path='', ros_package_path='')


def run_cli(*args, timeout=300):
    return subprocess.run([sys.executable, '-m', 'cage_ros.tools.cli', *map(str, args)],
                          capture_output=True,
                          text=True, timeout=timeout)


def test_expand_with_arguments_find_and_include():
    text = expand_xacro(XACRO, {'prefix': 'r_', 'finger_length': '0.03'},
                        resolver(xacro_test_hand=str(PKG)))
    robot = text[text.index('<robot'):]  # (the comments above it quote the source)
    assert 'r_finger3_joint2' in robot and '$(' not in robot and '${' not in robot
    hand = load_hand(XACRO, packages=resolver(xacro_test_hand=str(PKG)),
                     xacro_args={'prefix': 'r_', 'finger_length': '0.03'})
    assert hand.joint_names == tuple(f'r_finger{i}_joint1' for i in range(4))  # joint2 are mimic
    assert hand.base_frame == 'r_palm'
    # flat hand: finger tips at 0.014 + 2 * 0.03 from the centre
    # (joint2 = 0.5 * 0 + 0.1 rad, mimic)
    lo, hi = hand.geometry({j: 0.0 for j in hand.joint_names}).bounds()
    reach = 0.014 + 0.03 + 0.03 * np.cos(0.1)
    assert hi[0] == pytest.approx(reach, abs=1e-9)
    # the mimic joint follows its leader: q2 = 0.5 * q1 + 0.1
    poses = hand.link_poses({'r_finger0_joint1': 0.6})
    rel = np.linalg.inv(poses['r_finger0_link1']) @ poses['r_finger0_link2']
    assert np.arctan2(rel[0, 2], rel[0, 0]) == pytest.approx(-(0.5 * 0.6 + 0.1),
                                                             abs=1e-9)  # axis -y
    # another argument value changes the hand
    short = load_hand(XACRO, packages=resolver(xacro_test_hand=str(PKG)),
                      xacro_args={'finger_length': '0.01'})
    assert short.joint_names[0] == 'finger0_joint1'
    assert short.geometry({j: 0.0 for j in short.joint_names}).bounds()[1][0] < hi[0]


def test_find_uses_the_ament_prefix_path(tmp_path):
    prefix = tmp_path / 'install'
    share = prefix / 'share'
    share.mkdir(parents=True)
    (share / 'xacro_test_hand').symlink_to(PKG, target_is_directory=True)
    hand = load_hand(XACRO,
                     packages=PackageResolver(ament_prefix_path=str(prefix), ros_package_path=''))
    assert len(hand.joint_names) == 4


def test_xacro_errors_are_one_line():
    with pytest.raises(DescriptionError) as e:
        load_hand(XACRO, packages=resolver())  # $(find xacro_test_hand) fails
    assert (
        'xacro_test_hand' in str(e.value)
        and 'searched' in str(e.value)
        and '\n' not in str(e.value)
    )
    with pytest.raises(DescriptionError, match='no collision geometry'):
        load_hand(XACRO, packages=resolver(xacro_test_hand=str(PKG)),
                  xacro_args={'with_collision': 'false'})
    with pytest.raises(DescriptionError, match='not a .xacro file'):
        load_hand(PKG / 'package.xml', xacro_args={'a': '1'})
    with pytest.raises(DescriptionError, match='must be name:=value'):
        parse_xacro_args('prefix=r_')
    assert parse_xacro_args('a:=1 b:=x') == {'a': '1', 'b': 'x'}
    assert parse_xacro_args({'a': 1, 'b': True}) == {'a': '1', 'b': 'true'}


def test_node_parameters_name_the_parameter():
    hand = hand_from_parameters('paper', '', f'xacro_test_hand={PKG}', '')
    assert hand.name == 'paper_hand'
    hand = hand_from_parameters(str(XACRO), '', f'xacro_test_hand={PKG}', 'prefix:=l_')
    assert hand.base_frame == 'l_palm'
    for args, start in ((('paper', '', 'bad', ''), 'packages:'),
                        (('paper', '', '', 'x'), 'xacro_args:'),
                        ((str(XACRO), '', '', ''), 'hand:'),
                        (('paper', 'not xml', '', ''), 'robot_description')):
        with pytest.raises(DescriptionError) as e:
            hand_from_parameters(*args)
        assert str(e.value).startswith(start), (args, str(e.value))


def write_scene(tmp_path, extra=''):
    scene = tmp_path / 'scene.yaml'
    scene.write_text(f'hand: {XACRO}\n{extra}'
                     'joints: {finger0_joint1: 0.0, finger1_joint1: 0.0, finger2_joint1: 0.0, '
                     'finger3_joint1: 0.0}\n'
                     'object: {type: sphere, dimensions: [0.005]}\n'
                     'pose: {position: [0.0, 0.0, 0.01]}\n'
                     'grid: {voxel_size: 0.002, orientations: 576}\nmode: certified\n')
    return scene


def test_cli_check_with_package_and_xacro_arg(tmp_path):
    scene = write_scene(tmp_path, 'xacro_args: {finger_length: 0.02}\n')
    proc = run_cli('check', scene, '--json', '--package', f'xacro_test_hand={PKG}', '--xacro-arg',
                   'finger_length:=0.025')
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out['verdict'] == 'ESCAPES' and out['certified']  # a flat hand holds nothing
    # the scene file's packages key works too (relative to the scene's folder)
    scene = write_scene(tmp_path, f'packages: {{xacro_test_hand: {PKG}}}\n')
    proc = run_cli('check', scene, '--json')
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize('extra,args,message', [
    ('', [], "package 'xacro_test_hand' not found"),
    ('', ['--package', f'xacro_test_hand={PKG}', '--xacro-arg', 'with_collision:=false'],
     'no collision geometry'),
    ('packages: [a]\n', [], "'packages' must be a mapping"),
    ('xacro_args: 3\n', [], "'xacro_args' must be a mapping"),
])
def test_cli_refusals_exit_2_with_one_line(tmp_path, extra, args, message):
    proc = run_cli('check', write_scene(tmp_path, extra), *args)
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert 'internal error' not in proc.stderr


def test_cli_bad_option_is_a_usage_error(tmp_path):
    proc = run_cli('check', write_scene(tmp_path), '--package', 'no_equals_sign')
    assert proc.returncode == 2 and 'must be NAME=DIR' in proc.stderr


def test_batch_base_scene_with_packages(tmp_path):
    """
    `cage-ros batch`.

    The base scene's packages (relative to the scene) and xacro_args hold for every row, also when
    the rows' paths are relative to another folder (JSON Lines).
    """
    scene_dir, rows_dir = tmp_path / 'scenes', tmp_path / 'rows'
    scene_dir.mkdir()
    rows_dir.mkdir()
    (scene_dir / 'pkgs').mkdir()
    (scene_dir / 'pkgs' / 'xacro_test_hand').symlink_to(PKG, target_is_directory=True)
    scene = write_scene(scene_dir,
                        'packages: {xacro_test_hand: pkgs/xacro_test_hand}\nxacro_args: {prefix: '
                        'r_}\n')
    scene.write_text(scene.read_text().replace('finger', 'r_finger'))
    rows = rows_dir / 'q.jsonl'
    rows.write_text('{"id": "a", "pose": {"position": [0.0, 0.0, 0.01]}}\n'
                    '{"id": "b", "pose": {"position": [0.0, 0.0, 0.0]}}\n')
    out = tmp_path / 'out.csv'
    proc = run_cli('batch', rows, '--scene', scene, '-o', out, '--workers', '1', '--mode',
                   'certified')
    assert proc.returncode == 0, proc.stderr
    text = out.read_text()
    assert 'ESCAPES' in text and 'IN_COLLISION' in text, text  # b: the sphere's centre in the palm
