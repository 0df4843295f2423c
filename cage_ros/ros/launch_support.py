"""
What ``launch/cage.launch.py`` decides before it starts anything (no rclpy, no launch).

The launch file starts RViz only when ``rviz2`` can be found the way ``launch_ros`` finds a
node's executable (``<prefix of package rviz2>/lib/rviz2/rviz2``, executable), so that a
missing RViz is one clear log line instead of an aborted launch that leaves ``cage_node``
running as an orphan (issue 15).  These functions use only ``ament_index_python``, so they
are tested here, where ``launch`` itself cannot be installed.
"""

from __future__ import annotations

import os

#: the package and executable of RViz
RVIZ_PACKAGE = 'rviz2'
RVIZ_EXECUTABLE = 'rviz2'


def find_node_executable(package: str, executable: str) -> str | None:
    """
    Return the path that ``launch_ros`` would start for ``Node(package=..., executable=...)``.

    ``<prefix>/lib/<package>/<executable>`` in the ament index (``AMENT_PREFIX_PATH``), when it is
    an executable file; else ``None`` (package or executable missing).
    """
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        prefix = get_package_prefix(package)
    except (PackageNotFoundError, ValueError, LookupError):
        return None
    path = os.path.join(prefix, 'lib', package, executable)
    return path if os.path.isfile(path) and os.access(path, os.X_OK) else None


def rviz_missing_message() -> str:
    """Return the log line of a launch with ``rviz:=true`` on a machine without RViz."""
    return ('rviz:=true, but RViz was not found (no executable '
            f'lib/{RVIZ_PACKAGE}/{RVIZ_EXECUTABLE} '
            f"of a package '{RVIZ_PACKAGE}' on AMENT_PREFIX_PATH; on Ubuntu: apt install "
            f'ros-jazzy-rviz2): starting cage_node without RViz')
