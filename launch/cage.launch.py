"""
Start the caging monitor ``cage_node`` with the paper hand's parameters (issues 8, 15).

    ros2 launch cage_ros cage.launch.py                       # config/paper_hand.yaml
    ros2 launch cage_ros cage.launch.py rviz:=true            # and RViz with rviz/cage.rviz
    ros2 launch cage_ros cage.launch.py params_file:=/path/to/my_hand.yaml \
        joint_states:=/my_robot/joint_states

The node listens on ``joint_states`` (remapped by the ``joint_states`` argument) and publishes
``/cage_node/verdict``, ``/cage_node/free_components`` and ``/cage_node/markers`` in the hand's
base frame (``hand_base`` for the paper hand); ``/cage_node/check_cage`` answers queries.

RViz is started only when ``rviz2`` can be found (``cage_ros.ros.launch_support``); otherwise
the launch says so in one line and runs ``cage_node`` alone.  When either process exits, the
launch shuts down (and so stops the other): nothing is left running on its own.
"""

from cage_ros.ros.launch_support import (
    find_node_executable,
    RVIZ_EXECUTABLE,
    rviz_missing_message,
    RVIZ_PACKAGE,
)
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, LogInfo, OpaqueFunction, Shutdown
from launch.conditions import evaluate_condition_expression
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

PACKAGE = 'cage_ros'
PARAMS_FILE = ('config', 'paper_hand.yaml')
RVIZ_FILE = ('rviz', 'cage.rviz')


def _rviz(context, share):
    """Return the RViz node when ``rviz:=true`` and it can be found; a log line when it cannot."""
    if not evaluate_condition_expression(context, [LaunchConfiguration('rviz')]):
        return []
    if find_node_executable(RVIZ_PACKAGE, RVIZ_EXECUTABLE) is None:
        return [LogInfo(msg=rviz_missing_message())]
    return [Node(
        package=RVIZ_PACKAGE,
        executable=RVIZ_EXECUTABLE,
        name='rviz2',
        arguments=['-d', PathJoinSubstitution([share, *RVIZ_FILE])],
        output='log',
        on_exit=Shutdown(reason='rviz2 exited'),
    )]


def generate_launch_description():
    share = FindPackageShare(PACKAGE)
    params_file = LaunchConfiguration('params_file')
    joint_states = LaunchConfiguration('joint_states')
    return LaunchDescription([
        DeclareLaunchArgument('params_file',
                              default_value=PathJoinSubstitution([share, *PARAMS_FILE]),
                              description='cage_node parameter file (ROS 2 YAML)'),
        DeclareLaunchArgument('joint_states', default_value='/joint_states',
                              description="the hand's sensor_msgs/JointState topic"),
        DeclareLaunchArgument('rviz', default_value='false',
                              description="also start RViz with the package's cage.rviz (if rviz2 "
                                          'is installed)'),
        # decided before cage_node starts: a failure here cannot leave cage_node behind
        OpaqueFunction(function=_rviz, args=[share]),
        Node(
            package=PACKAGE,
            executable='cage_node',
            name='cage_node',
            output='screen',
            emulate_tty=True,
            parameters=[params_file],
            remappings=[('joint_states', joint_states)],
            on_exit=Shutdown(reason='cage_node exited'),
        ),
    ])
