"""cage_ros: decide whether a robot hand cages an object (6-D C-space discretisation).

The engine (everything but :mod:`cage_ros.node`) is plain numpy/scipy and never imports rclpy.
"""

__version__ = "0.1.0"

#: the public API (cage_ros/api.py), imported on first use so that ``import cage_ros`` stays cheap
_API = ("CageChecker", "CheckResult", "Query")


def __getattr__(name):
    if name in _API:
        from . import api

        return getattr(api, name)
    raise AttributeError(f"module 'cage_ros' has no attribute {name!r}")


def __dir__():
    return sorted([*globals(), *_API])
