"""
The docstring conventions (pydocstyle) on the whole package, as ROS 2 packages check them.

The test of ``ros2 pkg create --build-type ament_python`` (Jazzy): ``ament_pep257`` with its
default ``ament`` convention (pydocstyle's checks less D100-D107, D203, D212 and D404; so a
multi-line docstring's summary is on its second line, D213), on ``.`` and ``test`` from the
repository root, as test_flake8.py: every ``.py`` file outside the folders whose names start
with ``.`` or ``_``, less a colcon workspace at the root (build/, install/, log/).
"""

from pathlib import Path

from ament_pep257.main import main
import pytest

ROOT = Path(__file__).resolve().parents[1]
#: not ours: colcon's output when the repository root is used as the workspace
EXCLUDE = [str(ROOT / name) for name in ('build', 'install', 'log')]


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257(monkeypatch):
    monkeypatch.chdir(ROOT)
    rc = main(argv=['.', 'test', '--exclude', *EXCLUDE])
    assert rc == 0, 'Found code style errors / warnings'
