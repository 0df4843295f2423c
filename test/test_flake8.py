"""
flake8 with the ament settings on the whole package, as ROS 2 ament_python packages run it.

The test of ``ros2 pkg create --build-type ament_python`` (Jazzy): ``ament_flake8`` with its
own configuration (ament_flake8/configuration/ament_flake8.ini: the plugins' codes it ignores,
``import-order-style = google``, ``max-line-length = 99``), unchanged, on every ``.py`` file
under the repository root — cage_ros/, test/, bench/, scripts/, launch/, setup.py.  It runs
from the repository root (where ``make test`` and ``colcon test`` start), so that the result
does not depend on the folder pytest was started in.  ament_flake8 itself skips folders whose
names start with ``.`` or ``_`` (.venv/ with the msg_defs build tree, __pycache__/); what is
excluded on top is not ours: a colcon workspace at the repository root (build/, install/,
log/, with colcon's generated scripts).
"""

from pathlib import Path

from ament_flake8.main import main_with_errors
import pytest

ROOT = Path(__file__).resolve().parents[1]
#: colcon's output when the repository root is used as the workspace (.gitignore lists them);
#: absolute paths, so that only these folders are skipped
EXCLUDE = [str(ROOT / name) for name in ('build', 'install', 'log')]


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8(monkeypatch):
    monkeypatch.chdir(ROOT)
    rc, errors = main_with_errors(argv=['--exclude', *EXCLUDE])
    assert rc == 0, \
        'Found %d code style errors / warnings:\n' % len(errors) + \
        '\n'.join(errors)
