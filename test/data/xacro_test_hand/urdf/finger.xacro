<?xml version="1.0"?>
<!-- One finger: two links of radius-0 cylinders (segments), as the paper hand's limbs. -->
<robot xmlns:xacro="http://www.ros.org/wiki/xacro">
  <xacro:macro name="finger" params="prefix index angle length">
    <joint name="${prefix}finger${index}_joint1" type="revolute">
      <parent link="${prefix}palm"/>
      <child link="${prefix}finger${index}_link1"/>
      <origin xyz="${0.014*cos(angle)} ${0.014*sin(angle)} 0" rpy="0 0 ${angle}"/>
      <axis xyz="0 -1 0"/>
      <limit lower="-1.5708" upper="1.5708" effort="1" velocity="1"/>
    </joint>
    <link name="${prefix}finger${index}_link1">
      <collision>
        <origin xyz="${length/2} 0 0" rpy="0 ${pi/2} 0"/>
        <geometry><cylinder radius="0" length="${length}"/></geometry>
      </collision>
    </link>
    <joint name="${prefix}finger${index}_joint2" type="revolute">
      <parent link="${prefix}finger${index}_link1"/>
      <child link="${prefix}finger${index}_link2"/>
      <origin xyz="${length} 0 0"/>
      <axis xyz="0 -1 0"/>
      <limit lower="-1.5708" upper="1.5708" effort="1" velocity="1"/>
      <!-- the distal link follows the proximal one (coupled fingers) -->
      <mimic joint="${prefix}finger${index}_joint1" multiplier="0.5" offset="0.1"/>
    </joint>
    <link name="${prefix}finger${index}_link2">
      <collision>
        <origin xyz="${length/2} 0 0" rpy="0 ${pi/2} 0"/>
        <geometry><cylinder radius="0" length="${length}"/></geometry>
      </collision>
    </link>
  </xacro:macro>
</robot>
