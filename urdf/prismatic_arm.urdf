<?xml version="1.0"?>
<!--
  prismatic_arm: a small 6-joint serial test arm of the sclerp-planner project (RPRPRR).

  It exercises every joint kind the library plans with, on both kinematics backends
  (Pinocchio via planner.Robot and hand-coded POE via planner.poe.PoeRobot):
    * j1_base_yaw     revolute   about z
    * j2_lift         prismatic  along z (a vertical lift)
    * j3_shoulder     revolute   about y
    * j4_telescope    prismatic  along an axis that is not a coordinate axis (0.8 0 0.6)
    * j5_wrist_pitch  revolute   about an unaligned axis (0 0.6 0.8), in a rotated frame
    * j6_wrist_roll   continuous about x
  and a fixed tool frame "tool" with a rotated origin.
  Units: metres, radians, kilograms. Visuals are plain boxes and cylinders (no meshes).
  q = 0 is inside every limit.
-->
<robot name="prismatic_arm">
  <material name="grey"><color rgba="0.6 0.6 0.6 1"/></material>
  <material name="blue"><color rgba="0.2 0.4 0.8 1"/></material>
  <material name="orange"><color rgba="0.9 0.5 0.1 1"/></material>

  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <geometry><cylinder radius="0.08" length="0.1"/></geometry>
      <material name="grey"/>
    </visual>
  </link>

  <link name="turntable">
    <inertial>
      <origin xyz="0 0 0.075" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.005" ixy="0" ixz="0" iyy="0.005" iyz="0" izz="0.005"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.075" rpy="0 0 0"/>
      <geometry><box size="0.06 0.06 0.15"/></geometry>
      <material name="grey"/>
    </visual>
  </link>

  <link name="carriage">
    <inertial>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <mass value="0.8"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <geometry><box size="0.08 0.08 0.1"/></geometry>
      <material name="blue"/>
    </visual>
  </link>

  <link name="upper_arm">
    <inertial>
      <origin xyz="0.05 0 0" rpy="0 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/>
    </inertial>
    <visual>
      <origin xyz="0.05 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.03" length="0.1"/></geometry>
      <material name="orange"/>
    </visual>
  </link>

  <link name="forearm">
    <inertial>
      <origin xyz="0.1 0 0" rpy="0 0 0"/>
      <mass value="0.4"/>
      <inertia ixx="0.0005" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
    <visual>
      <origin xyz="0.1 0 0" rpy="0 0 0"/>
      <geometry><box size="0.2 0.04 0.04"/></geometry>
      <material name="blue"/>
    </visual>
  </link>

  <link name="wrist">
    <inertial>
      <origin xyz="0.04 0 0" rpy="0 0 0"/>
      <mass value="0.2"/>
      <inertia ixx="0.0002" ixy="0" ixz="0" iyy="0.0002" iyz="0" izz="0.0002"/>
    </inertial>
    <visual>
      <origin xyz="0.04 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.025" length="0.08"/></geometry>
      <material name="orange"/>
    </visual>
  </link>

  <link name="flange">
    <inertial>
      <origin xyz="0.03 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.0001" iyz="0" izz="0.0001"/>
    </inertial>
    <visual>
      <origin xyz="0.03 0 0" rpy="0 0 0"/>
      <geometry><box size="0.06 0.05 0.05"/></geometry>
      <material name="grey"/>
    </visual>
  </link>

  <link name="tool"/>

  <joint name="j1_base_yaw" type="revolute">
    <parent link="base_link"/>
    <child link="turntable"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" effort="50" velocity="2.0"/>
  </joint>

  <joint name="j2_lift" type="prismatic">
    <parent link="turntable"/>
    <child link="carriage"/>
    <origin xyz="0 0 0.15" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.05" upper="0.3" effort="200" velocity="0.5"/>
  </joint>

  <joint name="j3_shoulder" type="revolute">
    <parent link="carriage"/>
    <child link="upper_arm"/>
    <origin xyz="0.05 0 0.1" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.8" upper="1.8" effort="50" velocity="2.0"/>
  </joint>

  <joint name="j4_telescope" type="prismatic">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0.1 0 0" rpy="0 0.3 0"/>
    <axis xyz="0.8 0 0.6"/>
    <limit lower="-0.02" upper="0.25" effort="100" velocity="0.5"/>
  </joint>

  <joint name="j5_wrist_pitch" type="revolute">
    <parent link="forearm"/>
    <child link="wrist"/>
    <origin xyz="0.2 0 0" rpy="0.2 0 0.1"/>
    <axis xyz="0 0.6 0.8"/>
    <limit lower="-2.5" upper="2.5" effort="20" velocity="3.0"/>
  </joint>

  <joint name="j6_wrist_roll" type="continuous">
    <parent link="wrist"/>
    <child link="flange"/>
    <origin xyz="0.08 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit effort="10" velocity="4.0"/>
  </joint>

  <joint name="tool_joint" type="fixed">
    <parent link="flange"/>
    <child link="tool"/>
    <origin xyz="0.06 0.01 0" rpy="0 0.5 0.2"/>
  </joint>
</robot>
