"""
The ROS 2 shell: the node, message conversions, bag replay and the ROS commands.

:mod:`~cage_ros.ros.node` (``cage_node``), :mod:`~cage_ros.ros.ros_convert`,
:mod:`~cage_ros.ros.replay`, :mod:`~cage_ros.ros.call_cli`, :mod:`~cage_ros.ros.topic_cli`,
:mod:`~cage_ros.ros.live_demo`, :mod:`~cage_ros.ros.launch_support`.  The only part of
cage_ros that imports rclpy; it imports :mod:`cage_ros.engine`, :mod:`cage_ros.model` and
:mod:`cage_ros.monitor`, never :mod:`cage_ros.tools`.
"""
