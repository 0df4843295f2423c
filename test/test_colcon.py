"""
The ROS-native path of README.md: colcon finds both packages and builds them.

colcon's crawl stops at the first folder that is a package, so msg_defs/ (inside the
cage_ros package folder) is found only through a second base path. These tests run the
README's commands against the PyPI wheels of the venv that runs the tests.
"""

import os
from pathlib import Path
import shutil
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parents[1]
VENV = Path(sys.prefix)
COLCON = VENV / 'bin' / 'colcon'

pytestmark = pytest.mark.skipif(not COLCON.exists(),
                                reason='colcon is not in this venv (it is in requirements.lock)')


def _workspace(tmp_path):
    """<tmp>/ws/src/cage_ros: a copy of the repository as a clone would have it."""
    src = tmp_path / 'ws' / 'src' / 'cage_ros'
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        '.git', '.venv', 'build', 'install', 'log', '__pycache__', '.pytest_cache',
        '.hypothesis', '*.egg-info'))
    return src.parent.parent


def _env():
    env = dict(os.environ)
    env.update(AMENT_PREFIX_PATH=str(VENV), CMAKE_PREFIX_PATH=str(VENV),
               PATH=f"{VENV / 'bin'}{os.pathsep}{env.get('PATH', '')}")
    env.pop('PYTHONPATH', None)
    return env


def _colcon(ws, *args, timeout=300):
    return subprocess.run([str(COLCON), *args], cwd=ws, env=_env(), capture_output=True,
                          text=True, timeout=timeout, stdin=subprocess.DEVNULL)


def _listed(out):
    assert out.returncode == 0, out.stderr
    return {line.split('\t')[0]: line.split('\t')[-1] for line in out.stdout.splitlines() if line}


def test_colcon_finds_msg_defs_only_with_the_second_base_path(tmp_path):
    ws = _workspace(tmp_path)
    plain = _listed(_colcon(ws, '--log-base', os.devnull, 'list'))
    assert plain == {'cage_ros': '(ros.ament_python)'}
    found = _listed(_colcon(ws, '--log-base', os.devnull, 'list',
                            '--base-paths', 'src', 'src/cage_ros/msg_defs'))
    assert found == {'cage_ros': '(ros.ament_python)', 'cage_ros_interfaces': '(ros.ament_cmake)'}


def test_colcon_build_then_source_install(tmp_path):
    ws = _workspace(tmp_path)
    out = _colcon(ws, 'build', '--base-paths', 'src', 'src/cage_ros/msg_defs',
                  '--cmake-args', f"-DPython3_EXECUTABLE={VENV / 'bin' / 'python'}",
                  '-DBUILD_TESTING=OFF')
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert '2 packages finished' in out.stdout

    check = (
        'source install/setup.bash && '
        f"{VENV / 'bin' / 'python'} -c 'import cage_ros_interfaces.srv as s, cage_ros; "
        "print(s.__file__); print(cage_ros.__file__); s.CheckCage.Request()' && "
        'install/cage_ros/lib/cage_ros/cage-ros --help > /dev/null && echo ros-layout-ok'
    )
    run = subprocess.run(['bash', '-c', check], cwd=ws, env=_env(), capture_output=True,
                         text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert run.returncode == 0, run.stderr
    lines = run.stdout.split()
    # The types come from the workspace's install/, not from the venv.
    assert lines[0].startswith(str(ws / 'install' / 'cage_ros_interfaces'))
    assert lines[1].startswith(str(ws / 'install' / 'cage_ros'))
    assert lines[-1] == 'ros-layout-ok'
