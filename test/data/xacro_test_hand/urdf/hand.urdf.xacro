<?xml version="1.0"?>
<!-- A four-finger test hand: arguments, an include found with $(find), a package:// mesh. -->
<robot name="xacro_test_hand" xmlns:xacro="http://www.ros.org/wiki/xacro">
  <xacro:arg name="prefix" default=""/>
  <xacro:arg name="finger_length" default="0.02"/>
  <xacro:arg name="with_collision" default="true"/>
  <xacro:property name="prefix" value="$(arg prefix)"/>
  <xacro:property name="length" value="$(arg finger_length)"/>
  <xacro:include filename="$(find xacro_test_hand)/urdf/finger.xacro"/>

  <link name="${prefix}palm">
    <xacro:if value="$(arg with_collision)">
      <collision>
        <geometry><mesh filename="package://xacro_test_hand/meshes/palm.obj"/></geometry>
      </collision>
    </xacro:if>
  </link>
  <xacro:if value="$(arg with_collision)">
    <xacro:finger prefix="${prefix}" index="0" angle="0" length="${length}"/>
    <xacro:finger prefix="${prefix}" index="1" angle="${pi/2}" length="${length}"/>
    <xacro:finger prefix="${prefix}" index="2" angle="${pi}" length="${length}"/>
    <xacro:finger prefix="${prefix}" index="3" angle="${3*pi/2}" length="${length}"/>
  </xacro:if>
</robot>
