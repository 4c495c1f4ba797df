<?xml version="1.0"?>
<!-- capstep's DRC-HUBO+-like biped: the single source of its kinematics and inertia.
     Where each number comes from: common/robot/README.md. -->
<robot name="capstep_hubo">
  <!-- Each <visual> repeats its link's <collision>: what a viewer draws is what the simulator
       collides. -->
  <!-- floating base; the IMU sits at its origin -->
  <link name="pelvis">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="10"/>
      <inertia ixx="0.09375" ixy="0" ixz="0" iyy="0.0520833" iyz="0" izz="0.108333"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.2 0.3 0.15"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.2 0.3 0.15"/></geometry>
      <material name="capstep_grey"><color rgba="0.6 0.62 0.66 1"/></material>
    </visual>
  </link>
  <link name="imu">
  </link>
  <joint name="imu_mount" type="fixed">
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <parent link="pelvis"/>
    <child link="imu"/>
  </joint>
  <!-- torso with head and both arms lumped -->
  <link name="torso">
    <inertial>
      <origin xyz="0 0 0.08" rpy="0 0 0"/>
      <mass value="37"/>
      <inertia ixx="1.73438" ixy="0" ixz="0" iyy="1.3875" iyz="0" izz="0.901875"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.385" rpy="0 0 0"/>
      <geometry><box size="0.3 0.45 0.55"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0 0.385" rpy="0 0 0"/>
      <geometry><box size="0.3 0.45 0.55"/></geometry>
      <material name="capstep_grey"><color rgba="0.6 0.62 0.66 1"/></material>
    </visual>
  </link>
  <joint name="waist_yaw" type="revolute">
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
    <parent link="pelvis"/>
    <child link="torso"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.5" upper="1.5" effort="150" velocity="4"/>
    <dynamics damping="1" friction="0"/>
  </joint>
  <link name="r_hip_yaw_link">
    <inertial>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <mass value="1"/>
      <inertia ixx="0.00106667" ixy="0" ixz="0" iyy="0.00106667" iyz="0" izz="0.00106667"/>
    </inertial>
  </link>
  <joint name="r_hip_yaw" type="revolute">
    <origin xyz="0 -0.09 -0.09" rpy="0 0 0"/>
    <parent link="pelvis"/>
    <child link="r_hip_yaw_link"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.8" upper="0.8" effort="150" velocity="6"/>
    <dynamics damping="1" friction="0"/>
  </joint>
  <link name="r_hip_roll_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="2.5"/>
      <inertia ixx="0.00416667" ixy="0" ixz="0" iyy="0.00508333" iyz="0" izz="0.00508333"/>
    </inertial>
  </link>
  <joint name="r_hip_roll" type="revolute">
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <parent link="r_hip_yaw_link"/>
    <child link="r_hip_roll_link"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.5" upper="0.3" effort="300" velocity="6"/>
    <dynamics damping="1" friction="0"/>
  </joint>
  <link name="r_thigh">
    <inertial>
      <origin xyz="0 0 -0.16" rpy="0 0 0"/>
      <mass value="6.5"/>
      <inertia ixx="0.0925167" ixy="0" ixz="0" iyy="0.0925167" iyz="0" izz="0.0117"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.2" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.3"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0 -0.2" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.3"/></geometry>
      <material name="capstep_grey"><color rgba="0.6 0.62 0.66 1"/></material>
    </visual>
  </link>
  <joint name="r_hip_pitch" type="revolute">
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <parent link="r_hip_roll_link"/>
    <child link="r_thigh"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.8" upper="1" effort="300" velocity="6"/>
    <dynamics damping="1" friction="0"/>
  </joint>
  <link name="r_shank">
    <inertial>
      <origin xyz="0 0 -0.15" rpy="0 0 0"/>
      <mass value="4.5"/>
      <inertia ixx="0.0569625" ixy="0" ixz="0" iyy="0.0569625" iyz="0" izz="0.005625"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.19" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.26"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0 -0.19" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.26"/></geometry>
      <material name="capstep_grey"><color rgba="0.6 0.62 0.66 1"/></material>
    </visual>
  </link>
  <joint name="r_knee" type="revolute">
    <origin xyz="0 0 -0.4" rpy="0 0 0"/>
    <parent link="r_thigh"/>
    <child link="r_shank"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="2.5" effort="300" velocity="6"/>
    <dynamics damping="1" friction="0"/>
  </joint>
  <link name="r_ankle_pitch_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1"/>
      <inertia ixx="0.00106667" ixy="0" ixz="0" iyy="0.00106667" iyz="0" izz="0.00106667"/>
    </inertial>
  </link>
  <joint name="r_ankle_pitch" type="revolute">
    <origin xyz="0 0 -0.38" rpy="0 0 0"/>
    <parent link="r_shank"/>
    <child link="r_ankle_pitch_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.3" upper="1.3" effort="200" velocity="6"/>
    <dynamics damping="1" friction="0"/>
  </joint>
  <link name="r_ankle_roll_link">
    <inertial>
      <origin xyz="0 0 -0.02" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0.000216667" ixy="0" ixz="0" iyy="0.000216667" iyz="0" izz="0.0003"/>
    </inertial>
  </link>
  <joint name="r_ankle_roll" type="revolute">
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <parent link="r_ankle_pitch_link"/>
    <child link="r_ankle_roll_link"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.6" upper="0.6" effort="200" velocity="6"/>
    <dynamics damping="1" friction="0"/>
  </joint>
  <!-- sole 0.19 x 0.14 m; the F/T sensor is the joint into this link -->
  <link name="r_foot">
    <inertial>
      <origin xyz="0 0 -0.04" rpy="0 0 0"/>
      <mass value="2"/>
      <inertia ixx="0.00353333" ixy="0" ixz="0" iyy="0.0062833333" iyz="0" izz="0.0092833333"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.05" rpy="0 0 0"/>
      <geometry><box size="0.19 0.14 0.02"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0 -0.05" rpy="0 0 0"/>
      <geometry><box size="0.19 0.14 0.02"/></geometry>
      <material name="capstep_grey"><color rgba="0.6 0.62 0.66 1"/></material>
    </visual>
  </link>
  <joint name="r_ft" type="fixed">
    <origin xyz="0 0 -0.04" rpy="0 0 0"/>
    <parent link="r_ankle_roll_link"/>
    <child link="r_foot"/>
  </joint>
  <link name="r_sole">
  </link>
  <joint name="r_sole_frame" type="fixed">
    <origin xyz="0 0 -0.06" rpy="0 0 0"/>
    <parent link="r_foot"/>
    <child link="r_sole"/>
  </joint>
  <link name="l_hip_yaw_link">
    <inertial>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <mass value="1"/>
      <inertia ixx="0.00106667" ixy="0" ixz="0" iyy="0.00106667" iyz="0" izz="0.00106667"/>
    </inertial>
  </link>
  <joint name="l_hip_yaw" type="revolute">
    <origin xyz="0 0.09 -0.09" rpy="0 0 0"/>
    <parent link="pelvis"/>
    <child link="l_hip_yaw_link"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.8" upper="0.8" effort="150" velocity="6"/>
    <dynamics damping="1" friction="0"/>
  </joint>
  <link name="l_hip_roll_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="2.5"/>
      <inertia ixx="0.00416667" ixy="0" ixz="0" iyy="0.00508333" iyz="0" izz="0.00508333"/>
    </inertial>
  </link>
  <joint name="l_hip_roll" type="revolute">
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <parent link="l_hip_yaw_link"/>
    <child link="l_hip_roll_link"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.3" upper="0.5" effort="300" velocity="6"/>
    <dynamics damping="1" friction="0"/>
  </joint>
  <link name="l_thigh">
    <inertial>
      <origin xyz="0 0 -0.16" rpy="0 0 0"/>
      <mass value="6.5"/>
      <inertia ixx="0.0925167" ixy="0" ixz="0" iyy="0.0925167" iyz="0" izz="0.0117"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.2" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.3"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0 -0.2" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.3"/></geometry>
      <material name="capstep_grey"><color rgba="0.6 0.62 0.66 1"/></material>
    </visual>
  </link>
  <joint name="l_hip_pitch" type="revolute">
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <parent link="l_hip_roll_link"/>
    <child link="l_thigh"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.8" upper="1" effort="300" velocity="6"/>
    <dynamics damping="1" friction="0"/>
  </joint>
  <link name="l_shank">
    <inertial>
      <origin xyz="0 0 -0.15" rpy="0 0 0"/>
      <mass value="4.5"/>
      <inertia ixx="0.0569625" ixy="0" ixz="0" iyy="0.0569625" iyz="0" izz="0.005625"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.19" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.26"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0 -0.19" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.26"/></geometry>
      <material name="capstep_grey"><color rgba="0.6 0.62 0.66 1"/></material>
    </visual>
  </link>
  <joint name="l_knee" type="revolute">
    <origin xyz="0 0 -0.4" rpy="0 0 0"/>
    <parent link="l_thigh"/>
    <child link="l_shank"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="2.5" effort="300" velocity="6"/>
    <dynamics damping="1" friction="0"/>
  </joint>
  <link name="l_ankle_pitch_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1"/>
      <inertia ixx="0.00106667" ixy="0" ixz="0" iyy="0.00106667" iyz="0" izz="0.00106667"/>
    </inertial>
  </link>
  <joint name="l_ankle_pitch" type="revolute">
    <origin xyz="0 0 -0.38" rpy="0 0 0"/>
    <parent link="l_shank"/>
    <child link="l_ankle_pitch_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.3" upper="1.3" effort="200" velocity="6"/>
    <dynamics damping="1" friction="0"/>
  </joint>
  <link name="l_ankle_roll_link">
    <inertial>
      <origin xyz="0 0 -0.02" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0.000216667" ixy="0" ixz="0" iyy="0.000216667" iyz="0" izz="0.0003"/>
    </inertial>
  </link>
  <joint name="l_ankle_roll" type="revolute">
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <parent link="l_ankle_pitch_link"/>
    <child link="l_ankle_roll_link"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.6" upper="0.6" effort="200" velocity="6"/>
    <dynamics damping="1" friction="0"/>
  </joint>
  <!-- sole 0.19 x 0.14 m; the F/T sensor is the joint into this link -->
  <link name="l_foot">
    <inertial>
      <origin xyz="0 0 -0.04" rpy="0 0 0"/>
      <mass value="2"/>
      <inertia ixx="0.00353333" ixy="0" ixz="0" iyy="0.0062833333" iyz="0" izz="0.0092833333"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.05" rpy="0 0 0"/>
      <geometry><box size="0.19 0.14 0.02"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0 -0.05" rpy="0 0 0"/>
      <geometry><box size="0.19 0.14 0.02"/></geometry>
      <material name="capstep_grey"><color rgba="0.6 0.62 0.66 1"/></material>
    </visual>
  </link>
  <joint name="l_ft" type="fixed">
    <origin xyz="0 0 -0.04" rpy="0 0 0"/>
    <parent link="l_ankle_roll_link"/>
    <child link="l_foot"/>
  </joint>
  <link name="l_sole">
  </link>
  <joint name="l_sole_frame" type="fixed">
    <origin xyz="0 0 -0.06" rpy="0 0 0"/>
    <parent link="l_foot"/>
    <child link="l_sole"/>
  </joint>
</robot>
