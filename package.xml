<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>cage_ros</name>
  <version>0.1.0</version>
  <description>
    Decides whether a robot hand cages an object: discretises the object's 6-D configuration
    space (voxels x unit-quaternion samples), labels the free components and tells whether the
    object's component is bounded. A live node on joint_states, a CheckCage service with
    what-if queries, RViz markers and a command-line tool.
  </description>
  <maintainer email="cage-ros-maintainers@example.com">cage_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS messages and the node -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>shape_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>cage_ros_interfaces</exec_depend>

  <!-- The engine (rosdep keys). connected-components-3d, yourdfpy, trimesh and rosbags have
       no rosdep key in the standard sources: install them with pip from requirements-ros.txt
       (see README.md, "Full ROS 2 Jazzy install"). -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- `cage-ros render` (issue 8) -->
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- launch/cage.launch.py (issue 8); rviz2 is only needed for its rviz:=true option -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- poses in other frames than the hand's base frame (issue 18); optional at run time:
       without it such poses are refused -->
  <exec_depend>tf2_ros</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-catkin-pkg</test_depend>
  <!-- test/test_flake8.py, test/test_pep257.py -->
  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
