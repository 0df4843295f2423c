<?xml version="1.0"?>
<package format="3">
  <name>xacro_test_hand</name>
  <version>0.0.0</version>
  <description>A four-finger test hand written in xacro (test/model/test_xacro.py).</description>
  <maintainer email="none@example.com">cage_ros</maintainer>
  <license>Apache-2.0</license>
</package>
