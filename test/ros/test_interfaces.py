"""
The foundation: interfaces, package manifests, console scripts (colcon: test_colcon.py).

These fail when the set-up is broken (msg_defs not built or not importable, a manifest that
catkin_pkg rejects, a console script that points nowhere), before any caging test runs.
"""

import importlib
import importlib.metadata
import os
from pathlib import Path
import shutil
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parents[2]
MSG_DEFS = ROOT / 'msg_defs'


# ---- the interface contract (issue 2) ------------------------------------------------------

VERDICT_CONSTANTS = {'UNKNOWN': 0, 'CAGED': 1, 'ESCAPES': 2, 'UNCERTAIN': 3, 'IN_COLLISION': 4}

VERDICT_FIELDS = {
    'header': 'std_msgs/Header',
    'verdict': 'uint8',
    'certified': 'boolean',
    'free_components': 'uint32',
    'caged_volume': 'double',
    'orientation_samples': 'uint32',
    'voxel_size': 'double',
    'escape_path': 'geometry_msgs/PoseArray',
    'compute_time': 'double',
    'detail': 'string',
}

REQUEST_FIELDS = {
    'object_pose': 'geometry_msgs/PoseStamped',
    'joint_state': 'sensor_msgs/JointState',
    'object': 'shape_msgs/SolidPrimitive',
    'object_mesh': 'shape_msgs/Mesh',
    'orientation_samples': 'uint32',
    'voxel_size': 'double',
    'nominal': 'boolean',
}

RESPONSE_FIELDS = {
    'success': 'boolean',
    'message': 'string',
    'verdict': 'cage_ros_interfaces/CageVerdict',
}


def test_interfaces_import():
    msg = importlib.import_module('cage_ros_interfaces.msg')
    srv = importlib.import_module('cage_ros_interfaces.srv')
    assert hasattr(msg, 'CageVerdict')
    assert hasattr(srv, 'CheckCage')
    assert hasattr(srv.CheckCage, 'Request') and hasattr(srv.CheckCage, 'Response')


def test_verdict_constants():
    from cage_ros_interfaces.msg import CageVerdict

    for name, value in VERDICT_CONSTANTS.items():
        assert getattr(CageVerdict, name) == value, name
    # No other constants: the generated metaclass keeps the list.
    constants = getattr(type(CageVerdict), '_Metaclass_CageVerdict__constants', None)
    if constants is not None:
        assert dict(constants) == VERDICT_CONSTANTS


def test_field_names_types_and_order():
    from cage_ros_interfaces.msg import CageVerdict
    from cage_ros_interfaces.srv import CheckCage

    assert CageVerdict.get_fields_and_field_types() == VERDICT_FIELDS
    assert list(CageVerdict.get_fields_and_field_types()) == list(VERDICT_FIELDS)
    assert CheckCage.Request.get_fields_and_field_types() == REQUEST_FIELDS
    assert list(CheckCage.Request.get_fields_and_field_types()) == list(REQUEST_FIELDS)
    assert CheckCage.Response.get_fields_and_field_types() == RESPONSE_FIELDS


def test_defaults_mean_use_the_node_defaults():
    from cage_ros_interfaces.msg import CageVerdict
    from cage_ros_interfaces.srv import CheckCage

    req = CheckCage.Request()
    assert req.object.type == 0 and req.orientation_samples == 0 and req.voxel_size == 0.0
    assert list(req.joint_state.name) == [] and req.nominal is False
    assert list(req.object_mesh.triangles) == [] and list(req.object_mesh.vertices) == []
    assert CageVerdict().verdict == CageVerdict.UNKNOWN
    assert list(CageVerdict().escape_path.poses) == []


def _sample_verdict():
    from cage_ros_interfaces.msg import CageVerdict
    from geometry_msgs.msg import Pose

    v = CageVerdict()
    v.header.frame_id = 'hand_base'
    v.header.stamp.sec, v.header.stamp.nanosec = 12, 345
    v.verdict = CageVerdict.ESCAPES
    v.certified = True
    v.free_components = 3
    v.caged_volume = 0.0
    v.orientation_samples = 4608
    v.voxel_size = 0.001
    for i in range(3):
        p = Pose()
        p.position.z = 0.015 + 0.01 * i
        p.orientation.w = 1.0
        v.escape_path.poses.append(p)
    v.escape_path.header.frame_id = 'hand_base'
    v.compute_time = 1.25
    v.detail = 'the 0.015 m cube slips between two second links'
    return v


def test_verdict_round_trips_through_rclpy_serialization():
    from cage_ros_interfaces.msg import CageVerdict
    from rclpy.serialization import deserialize_message, serialize_message

    v = _sample_verdict()
    data = serialize_message(v)
    assert isinstance(data, bytes) and len(data) > 0
    back = deserialize_message(data, CageVerdict)
    assert back == v
    assert back.escape_path.poses[2].position.z == pytest.approx(0.035)


def test_check_cage_round_trips_through_rclpy_serialization():
    from cage_ros_interfaces.msg import CageVerdict
    from cage_ros_interfaces.srv import CheckCage
    from rclpy.serialization import deserialize_message, serialize_message
    from shape_msgs.msg import SolidPrimitive

    req = CheckCage.Request()
    req.object_pose.header.frame_id = 'hand_base'
    req.object_pose.pose.position.z = 0.015
    req.object_pose.pose.orientation.w = 1.0
    req.joint_state.name = ['f0_j0', 'f0_j1']
    req.joint_state.position = [0.8726646, 0.6981317]
    req.object.type = SolidPrimitive.BOX
    req.object.dimensions = [0.02, 0.02, 0.02]
    req.orientation_samples = 576
    req.voxel_size = 0.002
    req.nominal = True
    back = deserialize_message(serialize_message(req), CheckCage.Request)
    assert back == req
    assert list(back.object.dimensions) == pytest.approx([0.02, 0.02, 0.02])

    res = CheckCage.Response(success=True, message='', verdict=_sample_verdict())
    res.verdict.verdict = CageVerdict.CAGED
    back = deserialize_message(serialize_message(res), CheckCage.Response)
    assert back == res and back.verdict.verdict == CageVerdict.CAGED


def test_every_field_and_constant_is_commented():
    """The .msg/.srv files are the documentation: each field and constant has a comment."""
    from rosidl_adapter.parser import parse_message_file, parse_service_file

    spec = parse_message_file('cage_ros_interfaces', str(MSG_DEFS / 'msg' / 'CageVerdict.msg'))
    srv = parse_service_file('cage_ros_interfaces', str(MSG_DEFS / 'srv' / 'CheckCage.srv'))
    items = (
        list(spec.constants)
        + list(spec.fields)
        + list(srv.request.fields)
        + list(srv.response.fields)
    )
    missing = [item.name for item in items if not item.annotations.get('comment')]
    assert missing == []


# ---- package manifests -----------------------------------------------------------------------

def _parse_manifest(path):
    from catkin_pkg.package import parse_package

    return parse_package(str(path))  # raises InvalidPackage on an invalid manifest


def test_cage_ros_package_xml_parses():
    pkg = _parse_manifest(ROOT / 'package.xml')
    assert pkg.name == 'cage_ros' and pkg.package_format == 3
    assert pkg.get_build_type() == 'ament_python'
    deps = {d.name for d in pkg.exec_depends}
    assert {'rclpy', 'std_msgs', 'sensor_msgs', 'geometry_msgs', 'shape_msgs',
            'visualization_msgs', 'diagnostic_msgs', 'cage_ros_interfaces',
            'python3-numpy', 'python3-scipy', 'python3-yaml'} <= deps
    import cage_ros
    assert pkg.version == cage_ros.__version__


def test_cage_ros_interfaces_package_xml_parses():
    pkg = _parse_manifest(MSG_DEFS / 'package.xml')
    assert pkg.name == 'cage_ros_interfaces' and pkg.package_format == 3
    assert pkg.get_build_type() == 'ament_cmake'
    assert 'rosidl_interface_packages' in {g.name for g in pkg.member_of_groups}
    assert {'rosidl_default_generators', 'ament_cmake'} <= {d.name for d in pkg.buildtool_depends}


def test_ament_index_knows_both_packages():
    from ament_index_python.packages import get_package_share_directory

    share = Path(get_package_share_directory('cage_ros'))
    assert (share / 'package.xml').is_file()
    assert (Path(get_package_share_directory('cage_ros_interfaces')) / 'package.xml').is_file()


# ---- console scripts ---------------------------------------------------------------------

CONSOLE_SCRIPTS = {'cage-ros': 'cage_ros.tools.cli:main', 'cage_node': 'cage_ros.ros.node:main'}


def _console_scripts():
    dist = importlib.metadata.distribution('cage_ros')
    return {ep.name: ep for ep in dist.entry_points if ep.group == 'console_scripts'}


def test_console_scripts_are_declared():
    eps = _console_scripts()
    assert {name: ep.value for name, ep in eps.items()} == CONSOLE_SCRIPTS


@pytest.mark.parametrize('name', sorted(CONSOLE_SCRIPTS))
def test_console_script_target_is_importable_and_callable(name):
    assert callable(_console_scripts()[name].load())


def _installed_exe(name):
    """
    Return the console script as installed.

    <venv>/bin (pip), else <prefix>/lib/cage_ros (colcon).
    """
    candidates = [Path(sys.prefix) / 'bin' / name]
    try:
        from ament_index_python.packages import get_package_prefix
        candidates.append(Path(get_package_prefix('cage_ros')) / 'lib' / 'cage_ros' / name)
    except Exception:  # noqa: BLE001 - not registered: only the venv location is left
        pass
    which = shutil.which(name)
    candidates += [Path(which)] if which else []
    return next((c for c in candidates if c.is_file() and os.access(c, os.X_OK)), None)


IN_REPO_VENV = Path(sys.prefix).resolve() == (ROOT / '.venv').resolve()


@pytest.mark.parametrize('name', sorted(CONSOLE_SCRIPTS))
def test_console_script_is_installed(name):
    if IN_REPO_VENV:  # `make setup`: pip puts console scripts in .venv/bin
        exe = ROOT / '.venv' / 'bin' / name
        assert exe.is_file() and os.access(exe, os.X_OK), f'{exe} missing: run `make setup`'
    else:  # e.g. `colcon test` on a ROS install: <prefix>/lib/cage_ros
        assert _installed_exe(name) is not None, f'{name} is not installed'


def test_cage_ros_help_exits_zero():
    exe = _installed_exe('cage-ros')
    assert exe is not None
    out = subprocess.run([str(exe), '--help'], capture_output=True, text=True, timeout=60,
                         stdin=subprocess.DEVNULL)
    assert out.returncode == 0, out.stderr
    assert 'usage' in out.stdout.lower()
