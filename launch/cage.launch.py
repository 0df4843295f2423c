"""Start the caging monitor ``cage_node`` with the paper hand's parameters (issue 8).

    ros2 launch cage_ros cage.launch.py                       # config/paper_hand.yaml
    ros2 launch cage_ros cage.launch.py rviz:=true            # and RViz with rviz/cage.rviz
    ros2 launch cage_ros cage.launch.py params_file:=/path/to/my_hand.yaml \
        joint_states:=/my_robot/joint_states

The node listens on ``joint_states`` (remapped by the ``joint_states`` argument) and publishes
``/cage_node/verdict``, ``/cage_node/free_components`` and ``/cage_node/markers`` in the hand's
base frame (``hand_base`` for the paper hand); ``/cage_node/check_cage`` answers queries.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

PACKAGE = "cage_ros"
PARAMS_FILE = ("config", "paper_hand.yaml")
RVIZ_FILE = ("rviz", "cage.rviz")


def generate_launch_description():
    share = FindPackageShare(PACKAGE)
    params_file = LaunchConfiguration("params_file")
    joint_states = LaunchConfiguration("joint_states")
    return LaunchDescription([
        DeclareLaunchArgument("params_file", default_value=PathJoinSubstitution([share, *PARAMS_FILE]),
                              description="cage_node parameter file (ROS 2 YAML)"),
        DeclareLaunchArgument("joint_states", default_value="/joint_states",
                              description="the hand's sensor_msgs/JointState topic"),
        DeclareLaunchArgument("rviz", default_value="false",
                              description="also start RViz with the package's cage.rviz"),
        Node(
            package=PACKAGE,
            executable="cage_node",
            name="cage_node",
            output="screen",
            emulate_tty=True,
            parameters=[params_file],
            remappings=[("joint_states", joint_states)],
        ),
        Node(
            package="rviz2",
            executable="rviz2",
            name="rviz2",
            arguments=["-d", PathJoinSubstitution([share, *RVIZ_FILE])],
            condition=IfCondition(LaunchConfiguration("rviz")),
            output="log",
        ),
    ])
