"""
cage_ros: decide whether a robot hand cages an object (6-D C-space discretisation).

Layers, each importing only the ones above it in this list (test/test_layering.py checks it):

* :mod:`cage_ros.engine` — the caging engine (numpy/scipy, the C kernel); never imports rclpy;
* :mod:`cage_ros.model` — hands, ROS packages, robot descriptions and scene files, ROS-free;
* :mod:`cage_ros.api` — the public Python API (:class:`CageChecker`, :class:`CheckResult`,
  :class:`Query`, importable from ``cage_ros``);
* :mod:`cage_ros.monitor` — the live monitor's state, rules and scheduling, ROS-free;
* :mod:`cage_ros.ros` — the ROS 2 shell (the node, conversions, replay, ROS commands);
* :mod:`cage_ros.tools` — the ``cage-ros`` command line, render and batch.

Every user-facing error is a :class:`CageError` (``from cage_ros import CageError``).
"""

from .engine.errors import CageError

__version__ = '0.1.0'

#: the public API (cage_ros/api.py), imported on first use so that ``import cage_ros`` stays cheap
_API = ('CageChecker', 'CheckResult', 'Query')


def __getattr__(name):
    if name in _API:
        from . import api

        return getattr(api, name)
    raise AttributeError(f"module 'cage_ros' has no attribute {name!r}")


def __dir__():
    return sorted([*globals(), *_API])


__all__ = ['CageError', *_API]
