# cage_node parameters for the paper's case: the built-in eight-fingered hand ("paper",
# joints 50/40/40/40 deg from joint_states) monitoring a 0.020 m cube at the hand's centre.
# Expected verdict once all joints are received at the closed pose: CAGED (certified).
# Loaded by launch/cage.launch.py; by hand:
#   ros2 run cage_ros cage_node --ros-args --params-file config/paper_hand.yaml
# Units: metres, radians, seconds, bytes.  The table in README.md ("Parameters") explains each.
cage_node:
  ros__parameters:
    hand: paper                          # or a URDF / xacro file, or URDF text
    robot_description: ""                # URDF text; not empty: used instead of hand
    subscribe_robot_description: false   # true: the hand comes from the robot_description topic
    packages: ""                         # NAME=DIR items for package://NAME/ and $(find NAME)
    xacro_args: ""                       # name:=value items of a xacro hand
    base_frame: ""                       # empty: the URDF's root link (hand_base)
    object_type: box
    object_dimensions: [0.02, 0.02, 0.02]
    object_mesh: ""
    object_mesh_scale: 1.0
    object_position: [0.0, 0.0, 0.015]
    object_orientation: [0.0, 0.0, 0.0, 1.0]
    transform_timeout: 0.1                # s, tf2 wait for poses in other frames (only with tf2_ros)
    voxel_size: 0.001
    box_size: 0.1
    orientation_samples: 576
    mode: certified
    joint_tolerance: 0.001
    pose_tolerance: 0.0001
    joint_renames: ""                    # FROM:=TO items: q0:=finger0_joint1 q1:=finger0_joint2
    joint_renames_file: ""               # YAML file of renames (recorded_name: hand_joint_name)
    joint_strip_prefix: ""               # e.g. right_hand_ when joint_states names right_hand_finger0_joint1
    joint_add_prefix: ""
    require_all_joints: true
    joint_limit_tolerance: 0.05           # rad: joint_states further outside the limits are refused
    prismatic_limit_tolerance: 0.005      # m, the same for prismatic joints
    memory_budget: 4294967296
    time_budget: 2.0
    quick_time_budget: 0.15
    publish_markers: true
    max_marker_voxels: 20000
    diagnostics_period: 1.0
    max_concurrent_queries: 2
    max_queued_queries: 8
