"""
The command line and offline tools.

``cage-ros`` (:mod:`~cage_ros.tools.cli`), pictures (:mod:`~cage_ros.tools.render`), batch
screening (:mod:`~cage_ros.tools.batch`) and what the commands share
(:mod:`~cage_ros.tools.common`).

The top layer: it may import every other part of cage_ros (the ROS commands lazily, so that
``cage-ros check`` loads no rclpy); nothing imports it.
"""
