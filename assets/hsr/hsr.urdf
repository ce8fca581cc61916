<?xml version="1.0"?>
<!--
  A simplified Toyota HSR (Human Support Robot) for Sightline, written with
  primitive collision shapes only. Dimensions, joint origins, axes, limits and
  velocities follow ../shared/reference/FACTS.md (Toyota's public HSR
  description and the paper's reference code); no meshes are copied.

  Frames: base_link on the floor under the base centre, z up, x forward.
  head_rgbd_sensor_link is the depth camera's optical frame (z forward,
  x right, y down). At zero joints its origin is (-0.0598, 0.022, 0.9672).
-->
<robot name="hsr">
  <link name="base_link">
    <!-- Base: published diameter 430 mm; collision cylinder r 0.225 from z 0.02 to 0.155. -->
    <collision name="base">
      <origin xyz="0 0 0.0875" rpy="0 0 0"/>
      <geometry><cylinder radius="0.225" length="0.135"/></geometry>
    </collision>
  </link>

  <link name="body_link">
    <!-- Body column behind the base centre, r 0.17, z 0.155 to 0.70. -->
    <collision name="body_column">
      <origin xyz="0 0 0.2725" rpy="0 0 0"/>
      <geometry><cylinder radius="0.17" length="0.545"/></geometry>
    </collision>
  </link>
  <joint name="body_fixed_joint" type="fixed">
    <parent link="base_link"/>
    <child link="body_link"/>
    <origin xyz="-0.05 0 0.155" rpy="0 0 0"/>
  </joint>

  <link name="arm_link">
    <!-- Stowed arm: a box inside the footprint (corner radius 0.19 m < 0.235 m), z 0.20 to 0.73. -->
    <collision name="stowed_arm">
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.12 0.14 0.53"/></geometry>
    </collision>
  </link>
  <joint name="arm_fixed_joint" type="fixed">
    <parent link="base_link"/>
    <child link="arm_link"/>
    <origin xyz="0.11 0.05 0.465" rpy="0 0 0"/>
  </joint>

  <link name="torso_lift_link">
    <!-- Top of the torso under the head. -->
    <collision name="torso_top">
      <origin xyz="-0.04 0 -0.05" rpy="0 0 0"/>
      <geometry><box size="0.16 0.18 0.10"/></geometry>
    </collision>
  </link>
  <joint name="torso_lift_joint" type="prismatic">
    <parent link="base_link"/>
    <child link="torso_lift_link"/>
    <origin xyz="0 0 0.752" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.0" upper="0.345" effort="100.0" velocity="0.1"/>
  </joint>

  <link name="head_pan_link"/>
  <joint name="head_pan_joint" type="revolute">
    <parent link="torso_lift_link"/>
    <child link="head_pan_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.84" upper="1.75" effort="10.0" velocity="1.0"/>
  </joint>

  <link name="head_tilt_link">
    <!-- Head with the sensor housing. -->
    <collision name="head">
      <origin xyz="-0.06 0 0.12" rpy="0 0 0"/>
      <geometry><box size="0.16 0.24 0.18"/></geometry>
    </collision>
  </link>
  <joint name="head_tilt_joint" type="revolute">
    <parent link="head_pan_link"/>
    <child link="head_tilt_link"/>
    <origin xyz="0.02 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-1.57" upper="0.52" effort="10.0" velocity="1.0"/>
  </joint>

  <link name="head_rgbd_sensor_link"/>
  <joint name="head_rgbd_sensor_joint" type="fixed">
    <parent link="head_tilt_link"/>
    <child link="head_rgbd_sensor_link"/>
    <origin xyz="-0.0798 0.022 0.2152" rpy="-1.5707963267948966 0 -1.5707963267948966"/>
  </joint>
</robot>
