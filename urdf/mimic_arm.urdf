<?xml version="1.0"?>
<!--
  mimic_arm: a small serial test arm of the sclerp-planner project with two <mimic> joints on
  its chain (a four-bar-like elbow and a belt-driven telescope):
    * j1_yaw        revolute   about z
    * j2_shoulder   revolute   about y
    * j3_elbow      revolute   about y, mimics j2_shoulder: q3 = -0.5 q2 + 0.2, with limits
                    [-0.3, 0.5] that are tighter than j2's range maps to (they bound j2 to [-0.6, 1.0])
    * j4_slide      prismatic  along x
    * j5_extend     prismatic  along (0 0.6 0.8), mimics j4_slide: q5 = 2 q4 + 0.01
    * j6_roll       continuous about x
  and a fixed tool frame "tool" with a rotated origin. Planned joints: j1, j2, j4, j6.
  Units: metres, radians. No geometry (kinematics only).
-->
<robot name="mimic_arm">
  <link name="base_link"/>
  <link name="l1"/>
  <link name="l2"/>
  <link name="l3"/>
  <link name="l4"/>
  <link name="l5"/>
  <link name="l6"/>
  <link name="tool"/>

  <joint name="j1_yaw" type="revolute">
    <parent link="base_link"/><child link="l1"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.5" upper="2.5" effort="10" velocity="1.5"/>
  </joint>
  <joint name="j2_shoulder" type="revolute">
    <parent link="l1"/><child link="l2"/>
    <origin xyz="0 0.05 0.3" rpy="0.1 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.5" upper="1.5" effort="10" velocity="1.5"/>
  </joint>
  <joint name="j3_elbow" type="revolute">
    <parent link="l2"/><child link="l3"/>
    <origin xyz="0.35 0 0" rpy="0 0.2 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.3" upper="0.5" effort="10" velocity="1.5"/>
    <mimic joint="j2_shoulder" multiplier="-0.5" offset="0.2"/>
  </joint>
  <joint name="j4_slide" type="prismatic">
    <parent link="l3"/><child link="l4"/>
    <origin xyz="0.1 0 0" rpy="0 0 0.3"/>
    <axis xyz="1 0 0"/>
    <limit lower="0" upper="0.2" effort="10" velocity="0.5"/>
  </joint>
  <joint name="j5_extend" type="prismatic">
    <parent link="l4"/><child link="l5"/>
    <origin xyz="0.05 0 0" rpy="0 0 0"/>
    <axis xyz="0 0.6 0.8"/>
    <limit lower="0" upper="0.5" effort="10" velocity="1.0"/>
    <mimic joint="j4_slide" multiplier="2" offset="0.01"/>
  </joint>
  <joint name="j6_roll" type="continuous">
    <parent link="l5"/><child link="l6"/>
    <origin xyz="0.08 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
  </joint>
  <joint name="tool_joint" type="fixed">
    <parent link="l6"/><child link="tool"/>
    <origin xyz="0.05 0.01 0" rpy="0.3 -0.2 0.1"/>
  </joint>
</robot>
