"""
`cage-ros call`: YAML requests as `ros2 service call` takes them, responses as YAML.

The YAML → message filling is checked on the CheckCage request (nested messages, arrays,
defaults, every kind of mistake named by its field path); then `cage-ros call` runs as its
own process against an in-process node: a what-if query, a refusal, a missing service.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

from node_harness import Cage, CLOSED, graph, OPEN, watchdog  # noqa: F401 (autouse fixture)
import pytest
import yaml

pytest.importorskip('rclpy')
from cage_ros.ros.call_cli import (  # noqa: E402, I100
    fill_message,
    import_type,
    message_to_data,
    message_to_yaml,
    parse_yaml,
    RequestError,
)
from cage_ros_interfaces.srv import CheckCage  # noqa: E402

#: the README's example request (a what-if posture would list all 32 joints)
EXAMPLE = ('{object_pose: {header: {frame_id: hand_base}, pose: {position: {x: 0.0, y: 0.0, z: '
           '0.015}, '
           'orientation: {w: 1.0}}}, object: {type: 1, dimensions: [0.02, 0.02, 0.02]}, '
           'orientation_samples: 576, voxel_size: 0.002, nominal: true}')


def request(text: str):
    return fill_message(CheckCage.Request(), parse_yaml(text))


def test_flow_yaml_fills_nested_fields():
    r = request(EXAMPLE)
    assert r.object_pose.header.frame_id == 'hand_base'
    assert r.object_pose.pose.position.z == 0.015 and r.object_pose.pose.orientation.w == 1.0
    assert r.object.type == 1 and list(r.object.dimensions) == [0.02, 0.02, 0.02]
    assert r.orientation_samples == 576 and r.voxel_size == 0.002 and r.nominal is True
    r = request('{joint_state: {header: {stamp: {sec: 3, nanosec: 4}}, name: [finger0_joint1, '
                'finger0_joint2], '
                'position: [0.1, 2]}}')
    assert list(r.joint_state.name) == ['finger0_joint1', 'finger0_joint2']
    assert list(r.joint_state.position) == [0.1, 2.0]
    assert (r.joint_state.header.stamp.sec, r.joint_state.header.stamp.nanosec) == (3, 4)
    # block syntax and an empty request work too; untouched fields keep their defaults
    r = request('nominal: true\nvoxel_size: 0.003\n')
    assert r.nominal and r.voxel_size == 0.003 and r.object_pose.pose.orientation.w == 1.0
    assert request('') == CheckCage.Request() and request('{}') == CheckCage.Request()


@pytest.mark.parametrize('text, message', [
    ('{nominl: true}', r"has no field 'nominl'; its fields are: object_pose, joint_state"),
    ('{object_pose: {pose: {positon: {z: 0.1}}}}', r"has no field 'object_pose.pose.positon'"),
    ('{nominal: 1}', r'nominal: expected true or false, got 1'),
    ('{orientation_samples: -1}', r'orientation_samples: -1 is out of range for uint32'),
    ('{orientation_samples: 5.5}', r'orientation_samples: expected an integer'),
    ('{voxel_size: abc}', r"voxel_size: expected a number \(double\), got 'abc'"),
    ('{joint_state: {position: 0.1}}', r'joint_state.position: expected a list'),
    ('{joint_state: {position: [0.1, x]}}', r'joint_state.position\[1\]: expected a number'),
    ('{object_pose: 3}', r'object_pose: expected a mapping of field names'),
    ('{object: {type: 300}}', r'object.type: 300 is out of range for uint8'),
    ('[1, 2]', r'must be a YAML mapping of field names'),
    ('{nominal: [}', r'not valid YAML'),
    ('{a: &x 1, b: *x}', r'aliases are not allowed'),
])
def test_bad_requests_name_the_field(text, message):
    with pytest.raises(RequestError, match=message):
        request(text)


def test_response_prints_as_yaml_and_reads_back():
    resp = CheckCage.Response()
    resp.success = True
    resp.verdict.verdict = 1
    resp.verdict.free_components = 2
    resp.verdict.header.frame_id = 'hand_base'
    pose = resp.verdict.escape_path.poses
    from geometry_msgs.msg import Pose

    pose.append(Pose())
    text = message_to_yaml(resp)
    data = yaml.safe_load(text)
    assert data['success'] is True and data['verdict']['verdict'] == 1
    assert data['verdict']['escape_path']['poses'][0]['orientation']['w'] == 1.0
    again = fill_message(CheckCage.Response(), data)
    assert message_to_data(again) == message_to_data(resp)


def test_import_type():
    assert import_type('cage_ros_interfaces/srv/CheckCage') is CheckCage
    with pytest.raises(RequestError, match='unknown interface type'):
        import_type('no_pkg/srv/Nothing')
    with pytest.raises(RequestError, match='not an interface type name'):
        import_type('CheckCage')


def _flow(positions: dict) -> str:
    from cage_ros.ros.topic_cli import joint_state_yaml

    return joint_state_yaml(positions)


def run_call(*args, timeout=60):
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    return subprocess.run([sys.executable, '-m', 'cage_ros.tools.cli', 'call', *args],
                          capture_output=True,
                          text=True, timeout=timeout, env=env)


def test_call_command_against_a_node():
    with graph() as g:
        helper = g.helper('call_test')
        c = Cage(g, helper, 'cage_call')
        try:
            # a refusal first (no joint state yet): exit 3, the message in the YAML
            done = run_call('/cage_call/check_cage',
                            '{nominal: true, object_pose: {pose: {position: {z: 0.015}}}}')
            assert done.returncode == 3, done.stderr
            out = yaml.safe_load(done.stdout)
            assert out['success'] is False and 'no joint state received yet' in out['message']
            # a what-if query: the open hand, with the type named as for ros2 service call
            what_if = ('{object_pose: {pose: {position: {z: 0.015}}}, nominal: true, '
                       f'joint_state: {_flow(OPEN)}}}')
            t0 = time.monotonic()
            done = run_call('/cage_call/check_cage', what_if, '--type',
                            'cage_ros_interfaces/srv/CheckCage')
            took = time.monotonic() - t0
            assert done.returncode == 0, done.stderr
            out = yaml.safe_load(done.stdout)
            assert out['success'] is True and out['verdict']['verdict'] == 2  # ESCAPES
            assert out['verdict']['header']['frame_id'] == 'hand_base'
            assert 'requester: making request' in done.stderr
            # the closed hand cages the cube
            done = run_call('/cage_call/check_cage', what_if.replace(_flow(OPEN), _flow(CLOSED)))
            assert done.returncode == 0 and yaml.safe_load(done.stdout)['verdict']['verdict'] == 1
            print(f'\ncage-ros call (a process: start, discover, call, print): {took:.2f} s')
        finally:
            c.close()


def test_call_sends_a_mesh_file(tmp_path):
    """
    A mesh file named in a request file is read by the CLI and caged, certified.

    `object_mesh_file: cube.stl` (in millimetres, with object_mesh_scale) is read by the CLI
    and sent as the request's object_mesh: the closed hand cages it, certified.
    """
    import trimesh

    path = tmp_path / 'cube_mm.stl'
    trimesh.creation.box(extents=(20.0, 20.0, 20.0)).export(path)
    with graph() as g:
        helper = g.helper('call_mesh_test')
        c = Cage(g, helper, 'cage_call_mesh', mode='certified', time_budget=30.0)
        try:
            done = run_call('/cage_call_mesh/check_cage',
                            f'{{object_mesh_file: {path}, object_mesh_scale: 0.001, '
                            f'object_pose: {{pose: {{position: {{z: 0.015}}}}}}, joint_state: '
                            f'{_flow(CLOSED)}}}')
            assert done.returncode == 0, done.stderr
            out = yaml.safe_load(done.stdout)
            assert out['success'] is True and out['message'] == ''
            assert out['verdict']['verdict'] == 1 and out['verdict']['certified'] is True
            # a file that cannot be read is a bad request (exit 2), before touching the graph
            done = run_call('/cage_call_mesh/check_cage',
                            f"{{object_mesh_file: {tmp_path / 'no.stl'}}}")
            assert done.returncode == 2 and 'object_mesh_file: mesh file not found' in done.stderr
        finally:
            c.close()


def test_call_errors():
    # a bad request is refused before touching the graph
    done = run_call('/nowhere/check_cage', '{nominl: true}', '--type',
                    'cage_ros_interfaces/srv/CheckCage')
    assert done.returncode == 2 and "has no field 'nominl'" in done.stderr, done.stderr
    # no such service: exit 4 after the timeout
    t0 = time.monotonic()
    done = run_call('/nowhere/check_cage', '{}', '--timeout', '1.5')
    assert done.returncode == 4, done.stderr
    assert 'service /nowhere/check_cage not found within 1.5 s' in done.stderr
    assert time.monotonic() - t0 < 30
