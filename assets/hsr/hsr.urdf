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

  <!--
    The arm: lift, flex, roll, wrist flex, wrist roll (Toyota's joint names,
    origins, axes, limits and speeds). Its shapes are primitives written for
    Sightline: in the stowed "go" pose (lift 0, flex 0, roll -1.57, wrist flex
    -1.57, wrist roll 0) they stay inside the published stowed envelope
    x 0.047..0.206, y -0.120..0.144, z 0.200..0.732 of base_link.
  -->
  <link name="arm_lift_link">
    <!-- Shoulder carriage on the body's front, riding the lift: z 0.20 to 0.40 at lift 0. -->
    <collision name="shoulder">
      <origin xyz="0.12 0.075 -0.04" rpy="0 0 0"/>
      <geometry><box size="0.12 0.13 0.20"/></geometry>
    </collision>
  </link>
  <joint name="arm_lift_joint" type="prismatic">
    <parent link="base_link"/>
    <child link="arm_lift_link"/>
    <origin xyz="0 0 0.340" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.0" upper="0.69" effort="100.0" velocity="0.2"/>
  </joint>

  <link name="arm_flex_link">
    <!-- Upper arm, 0.345 m from the flex axis to the roll joint. -->
    <collision name="upper_arm">
      <origin xyz="0.005 0 0.17" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.26"/></geometry>
    </collision>
  </link>
  <joint name="arm_flex_joint" type="revolute">
    <parent link="arm_lift_link"/>
    <child link="arm_flex_link"/>
    <origin xyz="0.141 0.078 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.62" upper="0.0" effort="100.0" velocity="1.2"/>
  </joint>

  <link name="arm_roll_link">
    <!-- Elbow and wrist housing round the roll and wrist-flex joints. -->
    <collision name="wrist_housing">
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.045"/></geometry>
    </collision>
  </link>
  <joint name="arm_roll_joint" type="revolute">
    <parent link="arm_flex_link"/>
    <child link="arm_roll_link"/>
    <origin xyz="0.005 0 0.345" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.09" upper="3.84" effort="100.0" velocity="2.0"/>
  </joint>

  <link name="wrist_flex_link"/>
  <joint name="wrist_flex_joint" type="revolute">
    <parent link="arm_roll_link"/>
    <child link="wrist_flex_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-1.92" upper="1.22" effort="100.0" velocity="1.5"/>
  </joint>

  <link name="wrist_roll_link">
    <!-- Wrist between the flex axis and the palm. -->
    <collision name="wrist">
      <origin xyz="0 0 0.06" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.08"/></geometry>
    </collision>
  </link>
  <joint name="wrist_roll_joint" type="revolute">
    <parent link="wrist_flex_link"/>
    <child link="wrist_roll_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.92" upper="3.67" effort="100.0" velocity="1.5"/>
  </joint>

  <link name="hand_palm_link">
    <!-- Palm and closed fingers: z is the approach direction, y the opening. -->
    <collision name="hand">
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.06 0.10 0.11"/></geometry>
    </collision>
  </link>
  <joint name="hand_palm_joint" type="fixed">
    <parent link="wrist_roll_link"/>
    <child link="hand_palm_link"/>
    <origin xyz="0.012 0 0.1405" rpy="0 0 3.141592653589793"/>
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
    <!-- The torso rises with the arm, at half its speed (so the camera does too). -->
    <mimic joint="arm_lift_joint" multiplier="0.5" offset="0.0"/>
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
