<?xml version="1.0"?>
<!-- Hubot: the partner robot of hubotd (docs/design.md §2). The single source of geometry, limits
     and masses: the PyBullet twin loads it, and the planners' numpy kinematics are parsed from it.
     Frames follow REP-103 (x forward, y left, z up; metres, radians). base_link is on the floor
     under the robot's centre. With every joint at 0 the arms hang straight down and the head
     looks forward. Positive shoulder pitch raises the arm forward, positive shoulder roll moves
     it outward (away from the body), positive elbow flexes it forward, positive head tilt looks
     down. Servo joints: XM430-W350 (4.1 N·m stall, 4.8 rad/s no load). -->
<robot name="hubot">
  <material name="grey"><color rgba="0.55 0.57 0.6 1"/></material>
  <material name="white"><color rgba="0.92 0.92 0.9 1"/></material>
  <material name="black"><color rgba="0.1 0.1 0.1 1"/></material>
  <material name="orange"><color rgba="0.95 0.55 0.15 1"/></material>
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.2" rpy="0 0 0"/>
      <mass value="25"/>
      <inertia ixx="0.434167" ixy="0" ixz="0" iyy="0.621667" iyz="0" izz="0.854167"/>
    </inertial>
    <visual><origin xyz="0 0 0.2"/><geometry><box size="0.5 0.4 0.22"/></geometry><material name="grey"/></visual>
    <collision><origin xyz="0 0 0.2"/><geometry><box size="0.5 0.4 0.22"/></geometry></collision>
  </link>
  <link name="wheel_left_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1"/>
      <inertia ixx="0.00173333" ixy="0" ixz="0" iyy="0.00173333" iyz="0" izz="0.0032"/>
    </inertial>
    <visual><origin rpy="1.5707963 0 0"/><geometry><cylinder radius="0.08" length="0.04"/></geometry><material name="black"/></visual>
    <collision><origin rpy="1.5707963 0 0"/><geometry><cylinder radius="0.08" length="0.04"/></geometry></collision>
  </link>
  <joint name="wheel_left" type="continuous">
    <parent link="base_link"/><child link="wheel_left_link"/>
    <origin xyz="0 0.23 0.08" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="20" velocity="30"/>
    <dynamics damping="0.01" friction="0"/>
  </joint>
  <link name="wheel_right_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1"/>
      <inertia ixx="0.00173333" ixy="0" ixz="0" iyy="0.00173333" iyz="0" izz="0.0032"/>
    </inertial>
    <visual><origin rpy="1.5707963 0 0"/><geometry><cylinder radius="0.08" length="0.04"/></geometry><material name="black"/></visual>
    <collision><origin rpy="1.5707963 0 0"/><geometry><cylinder radius="0.08" length="0.04"/></geometry></collision>
  </link>
  <joint name="wheel_right" type="continuous">
    <parent link="base_link"/><child link="wheel_right_link"/>
    <origin xyz="0 -0.23 0.08" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="20" velocity="30"/>
    <dynamics damping="0.01" friction="0"/>
  </joint>
  <link name="caster_front_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.000192" ixy="0" ixz="0" iyy="0.000192" iyz="0" izz="0.000192"/>
    </inertial>
    <visual><geometry><sphere radius="0.04"/></geometry><material name="black"/></visual>
    <collision><geometry><sphere radius="0.04"/></geometry></collision>
  </link>
  <joint name="caster_front" type="fixed">
    <parent link="base_link"/><child link="caster_front_link"/>
    <origin xyz="0.19 0 0.04" rpy="0 0 0"/>
  </joint>
  <link name="caster_rear_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.000192" ixy="0" ixz="0" iyy="0.000192" iyz="0" izz="0.000192"/>
    </inertial>
    <visual><geometry><sphere radius="0.04"/></geometry><material name="black"/></visual>
    <collision><geometry><sphere radius="0.04"/></geometry></collision>
  </link>
  <joint name="caster_rear" type="fixed">
    <parent link="base_link"/><child link="caster_rear_link"/>
    <origin xyz="-0.19 0 0.04" rpy="0 0 0"/>
  </joint>
  <link name="torso_link">
    <inertial>
      <origin xyz="0 0 0.4" rpy="0 0 0"/>
      <mass value="6"/>
      <inertia ixx="0.365" ixy="0" ixz="0" iyy="0.3442" iyz="0" izz="0.0692"/>
    </inertial>
    <visual><origin xyz="0 0 0.4"/><geometry><box size="0.22 0.3 0.8"/></geometry><material name="white"/></visual>
    <collision><origin xyz="0 0 0.4"/><geometry><box size="0.22 0.3 0.8"/></geometry></collision>
  </link>
  <joint name="torso_fixed" type="fixed">
    <parent link="base_link"/><child link="torso_link"/>
    <origin xyz="0 0 0.31" rpy="0 0 0"/>
  </joint>
  <link name="neck_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.00025" ixy="0" ixz="0" iyy="0.00025" iyz="0" izz="0.00018"/>
    </inertial>
    <visual><origin xyz="0 0 0.04"/><geometry><cylinder radius="0.03" length="0.08"/></geometry><material name="grey"/></visual>
  </link>
  <joint name="head_pan" type="revolute">
    <parent link="torso_link"/><child link="neck_link"/>
    <origin xyz="0 0 0.80" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.6" upper="1.6" effort="4.1" velocity="4.8"/>
    <dynamics damping="0.05" friction="0"/>
  </joint>
  <link name="head_link">
    <inertial>
      <origin xyz="0 0 0.06" rpy="0 0 0"/>
      <mass value="1"/>
      <inertia ixx="0.00483333" ixy="0" ixz="0" iyy="0.00426667" iyz="0" izz="0.00483333"/>
    </inertial>
    <visual><origin xyz="0 0 0.06"/><geometry><box size="0.16 0.18 0.16"/></geometry><material name="white"/></visual>
    <collision><origin xyz="0 0 0.06"/><geometry><box size="0.16 0.18 0.16"/></geometry></collision>
  </link>
  <joint name="head_tilt" type="revolute">
    <parent link="neck_link"/><child link="head_link"/>
    <origin xyz="0 0 0.08" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.6" upper="0.9" effort="4.1" velocity="4.8"/>
    <dynamics damping="0.05" friction="0"/>
  </joint>
  <link name="camera_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="1e-05" ixy="0" ixz="0" iyy="1e-05" iyz="0" izz="1e-05"/>
    </inertial>
    <visual><origin rpy="0 1.5707963 0"/><geometry><cylinder radius="0.02" length="0.02"/></geometry><material name="black"/></visual>
  </link>
  <joint name="camera_fixed" type="fixed">
    <parent link="head_link"/><child link="camera_link"/>
    <origin xyz="0.09 0 0.07" rpy="0 0 0"/>
  </joint>
  <link name="r_shoulder_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.15"/>
      <inertia ixx="6.25e-05" ixy="0" ixz="0" iyy="6.25e-05" iyz="0" izz="6.25e-05"/>
    </inertial>
    <visual><geometry><sphere radius="0.035"/></geometry><material name="orange"/></visual>
  </link>
  <joint name="r_shoulder_pitch" type="revolute">
    <parent link="torso_link"/><child link="r_shoulder_link"/>
    <origin xyz="0 -0.19 0.69" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-0.8" upper="3.0" effort="4.1" velocity="4.8"/>
    <dynamics damping="0.05" friction="0"/>
  </joint>
  <link name="r_upper_arm_roll_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="2.66667e-05" ixy="0" ixz="0" iyy="2.66667e-05" iyz="0" izz="2.66667e-05"/>
    </inertial>
  </link>
  <joint name="r_shoulder_roll" type="revolute">
    <parent link="r_shoulder_link"/><child link="r_upper_arm_roll_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-0.3" upper="1.6" effort="4.1" velocity="4.8"/>
    <dynamics damping="0.05" friction="0"/>
  </joint>
  <link name="r_upper_arm_link">
    <inertial>
      <origin xyz="0 0 -0.125" rpy="0 0 0"/>
      <mass value="0.35"/>
      <inertia ixx="0.00190167" ixy="0" ixz="0" iyy="0.00190167" iyz="0" izz="0.0001575"/>
    </inertial>
    <visual><origin xyz="0 0 -0.125"/><geometry><cylinder radius="0.03" length="0.25"/></geometry><material name="white"/></visual>
    <collision><origin xyz="0 0 -0.125"/><geometry><cylinder radius="0.03" length="0.21"/></geometry></collision>
  </link>
  <joint name="r_shoulder_yaw" type="revolute">
    <parent link="r_upper_arm_roll_link"/><child link="r_upper_arm_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.6" upper="1.6" effort="4.1" velocity="4.8"/>
    <dynamics damping="0.05" friction="0"/>
  </joint>
  <link name="r_forearm_link">
    <inertial>
      <origin xyz="0 0 -0.125" rpy="0 0 0"/>
      <mass value="0.25"/>
      <inertia ixx="0.00134114" ixy="0" ixz="0" iyy="0.00134114" iyz="0" izz="7.8125e-05"/>
    </inertial>
    <visual><origin xyz="0 0 -0.125"/><geometry><cylinder radius="0.025" length="0.25"/></geometry><material name="white"/></visual>
    <collision><origin xyz="0 0 -0.125"/><geometry><cylinder radius="0.025" length="0.21"/></geometry></collision>
  </link>
  <joint name="r_elbow" type="revolute">
    <parent link="r_upper_arm_link"/><child link="r_forearm_link"/>
    <origin xyz="0 0 -0.25" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0.0" upper="2.4" effort="4.1" velocity="4.8"/>
    <dynamics damping="0.05" friction="0"/>
  </joint>
  <link name="r_hand_link">
    <inertial>
      <origin xyz="0 0 -0.03" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="6.66665e-05" ixy="0" ixz="0" iyy="8.33335e-05" iyz="0" izz="4.33333e-05"/>
    </inertial>
    <visual><origin xyz="0 0 -0.03"/><geometry><box size="0.06 0.04 0.06"/></geometry><material name="orange"/></visual>
    <collision><origin xyz="0 0 -0.03"/><geometry><box size="0.06 0.04 0.06"/></geometry></collision>
  </link>
  <joint name="r_wrist_fixed" type="fixed">
    <parent link="r_forearm_link"/><child link="r_hand_link"/>
    <origin xyz="0 0 -0.25" rpy="0 0 0"/>
  </joint>
  <link name="r_finger_link">
    <inertial>
      <origin xyz="0 0 -0.03" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="1.875e-05" ixy="0" ixz="0" iyy="1.54167e-05" iyz="0" izz="4.16667e-06"/>
    </inertial>
    <visual><origin xyz="0 0 -0.03"/><geometry><box size="0.01 0.03 0.06"/></geometry><material name="black"/></visual>
  </link>
  <joint name="r_gripper" type="revolute">
    <parent link="r_hand_link"/><child link="r_finger_link"/>
    <origin xyz="0.03 0 -0.06" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0.0" upper="1.0" effort="4.1" velocity="4.8"/>
    <dynamics damping="0.02" friction="0"/>
  </joint>
  <link name="l_shoulder_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.15"/>
      <inertia ixx="6.25e-05" ixy="0" ixz="0" iyy="6.25e-05" iyz="0" izz="6.25e-05"/>
    </inertial>
    <visual><geometry><sphere radius="0.035"/></geometry><material name="orange"/></visual>
  </link>
  <joint name="l_shoulder_pitch" type="revolute">
    <parent link="torso_link"/><child link="l_shoulder_link"/>
    <origin xyz="0 0.19 0.69" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-0.8" upper="3.0" effort="4.1" velocity="4.8"/>
    <dynamics damping="0.05" friction="0"/>
  </joint>
  <link name="l_upper_arm_roll_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="2.66667e-05" ixy="0" ixz="0" iyy="2.66667e-05" iyz="0" izz="2.66667e-05"/>
    </inertial>
  </link>
  <joint name="l_shoulder_roll" type="revolute">
    <parent link="l_shoulder_link"/><child link="l_upper_arm_roll_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.3" upper="1.6" effort="4.1" velocity="4.8"/>
    <dynamics damping="0.05" friction="0"/>
  </joint>
  <link name="l_upper_arm_link">
    <inertial>
      <origin xyz="0 0 -0.125" rpy="0 0 0"/>
      <mass value="0.35"/>
      <inertia ixx="0.00190167" ixy="0" ixz="0" iyy="0.00190167" iyz="0" izz="0.0001575"/>
    </inertial>
    <visual><origin xyz="0 0 -0.125"/><geometry><cylinder radius="0.03" length="0.25"/></geometry><material name="white"/></visual>
    <collision><origin xyz="0 0 -0.125"/><geometry><cylinder radius="0.03" length="0.21"/></geometry></collision>
  </link>
  <joint name="l_shoulder_yaw" type="revolute">
    <parent link="l_upper_arm_roll_link"/><child link="l_upper_arm_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.6" upper="1.6" effort="4.1" velocity="4.8"/>
    <dynamics damping="0.05" friction="0"/>
  </joint>
  <link name="l_forearm_link">
    <inertial>
      <origin xyz="0 0 -0.125" rpy="0 0 0"/>
      <mass value="0.25"/>
      <inertia ixx="0.00134114" ixy="0" ixz="0" iyy="0.00134114" iyz="0" izz="7.8125e-05"/>
    </inertial>
    <visual><origin xyz="0 0 -0.125"/><geometry><cylinder radius="0.025" length="0.25"/></geometry><material name="white"/></visual>
    <collision><origin xyz="0 0 -0.125"/><geometry><cylinder radius="0.025" length="0.21"/></geometry></collision>
  </link>
  <joint name="l_elbow" type="revolute">
    <parent link="l_upper_arm_link"/><child link="l_forearm_link"/>
    <origin xyz="0 0 -0.25" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0.0" upper="2.4" effort="4.1" velocity="4.8"/>
    <dynamics damping="0.05" friction="0"/>
  </joint>
  <link name="l_hand_link">
    <inertial>
      <origin xyz="0 0 -0.03" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="6.66665e-05" ixy="0" ixz="0" iyy="8.33335e-05" iyz="0" izz="4.33333e-05"/>
    </inertial>
    <visual><origin xyz="0 0 -0.03"/><geometry><box size="0.06 0.04 0.06"/></geometry><material name="orange"/></visual>
    <collision><origin xyz="0 0 -0.03"/><geometry><box size="0.06 0.04 0.06"/></geometry></collision>
  </link>
  <joint name="l_wrist_fixed" type="fixed">
    <parent link="l_forearm_link"/><child link="l_hand_link"/>
    <origin xyz="0 0 -0.25" rpy="0 0 0"/>
  </joint>
  <link name="l_finger_link">
    <inertial>
      <origin xyz="0 0 -0.03" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="1.875e-05" ixy="0" ixz="0" iyy="1.54167e-05" iyz="0" izz="4.16667e-06"/>
    </inertial>
    <visual><origin xyz="0 0 -0.03"/><geometry><box size="0.01 0.03 0.06"/></geometry><material name="black"/></visual>
  </link>
  <joint name="l_gripper" type="revolute">
    <parent link="l_hand_link"/><child link="l_finger_link"/>
    <origin xyz="0.03 0 -0.06" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0.0" upper="1.0" effort="4.1" velocity="4.8"/>
    <dynamics damping="0.02" friction="0"/>
  </joint>
</robot>
