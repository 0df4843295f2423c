"""
The live monitor without ROS: what ``cage_node`` knows and decides, testable without rclpy.

:mod:`~cage_ros.monitor.intake` (the rules for joint states, stamps, poses and service
requests — stated there once), :mod:`~cage_ros.monitor.params` (the parameter table and the
typed :class:`~cage_ros.monitor.params.NodeConfig`), :mod:`~cage_ros.monitor.core`
(:class:`~cage_ros.monitor.core.CageMonitor`: the merged state, the quick-then-refine
worker, the result cache, the statistics).  Imports :mod:`cage_ros.engine` and
:mod:`cage_ros.model`, never ROS; :mod:`cage_ros.ros.node` wires ROS to it.
"""
