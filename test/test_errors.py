"""
One base for the user-facing errors (issue 16).

``except cage_ros.CageError`` catches every error class the package defines, and each keeps its
name and its old base.
"""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import cage_ros
from cage_ros import CageError
import pytest

PACKAGE_DIR = Path(__file__).resolve().parents[1] / 'cage_ros'
#: not errors of the user's input: control flow inside one module
INTERNAL = {'PlanTimeout', 'Cancelled', 'Refusal', '_Proved', '_Refused'}
ROS_LAYER = ('ros',)


def error_classes() -> list[tuple[str, str]]:
    """
    Return ``(module, class)`` of every error or exception class of the package.

    Every class whose name ends in Error or Exception or that derives from one of those.
    """
    out = []
    for path in sorted(PACKAGE_DIR.rglob('*.py')):
        module = '.'.join(path.relative_to(PACKAGE_DIR.parent).with_suffix('').parts)
        for node in ast.parse(path.read_text()).body:
            if isinstance(node, ast.ClassDef) and node.name not in INTERNAL:
                bases = {getattr(b, 'id', getattr(b, 'attr', '')) for b in node.bases}
                if node.name.endswith(('Error',
                                       'NotFound')) or bases & {'Exception', 'ValueError'}:
                    out.append((module, node.name))
    return out


def test_the_user_facing_errors_are_found():
    names = {name for _m, name in error_classes()}
    assert {'HandError', 'ShapeError', 'QueryError', 'SceneError', 'ConfigError', 'BagError',
            'PackageNotFound', 'RenderError', 'BatchError'} <= names, names


@pytest.mark.parametrize('module,name', error_classes())
def test_every_error_is_a_cage_error(module, name):
    if module.split('.')[1] in ROS_LAYER:
        pytest.importorskip('rclpy')
    cls = getattr(importlib.import_module(module), name)
    assert issubclass(cls, CageError), f'{module}.{name} does not derive from CageError'


def test_old_bases_are_kept_and_one_except_catches_them():
    from cage_ros.engine.objects import from_name, ShapeError
    from cage_ros.engine.result import QueryError
    from cage_ros.model.hand import Hand, HandError

    assert issubclass(ShapeError, ValueError) and issubclass(QueryError, ValueError)
    assert issubclass(HandError, ValueError)
    for bad in (lambda: from_name('torus', (1.0,)), lambda: Hand.from_urdf('<robot')):
        with pytest.raises(CageError):
            bad()
    assert 'CageError' in cage_ros.__all__ and cage_ros.CageError is CageError
