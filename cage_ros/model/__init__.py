"""
The inputs of a query, ROS-free: hands, ROS packages, robot descriptions, scene files.

:mod:`~cage_ros.model.hand` (URDF to :class:`~cage_ros.engine.geometry.HandGeometry`),
:mod:`~cage_ros.model.packages` (``package://`` lookup without ROS),
:mod:`~cage_ros.model.description` (xacro, ``robot_description``),
:mod:`~cage_ros.model.scene` (scene YAML files), :mod:`~cage_ros.model.joint_names`
(joint-name maps).  Imports only :mod:`cage_ros.engine`; never rclpy.
"""
