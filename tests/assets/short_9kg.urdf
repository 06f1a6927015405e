<?xml version="1.0"?>
<!--
  tests/assets/short_9kg.xml written as URDF (for the tests of the URDF loader): the same links,
  masses, inertias, joint axes, limits and torque limits (`effort`), primitive geometry only (no
  mesh files). URDF has no floating joint: the loader adds the free-flyer base. Each foot is a
  link of its own on a fixed joint, as in most published quadruped URDFs.
-->
<robot name="short_9kg">
  <link name="trunk">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="3.8"/>
      <inertia ixx="0.00573" ixy="0" ixz="0" iyy="0.0274" iyz="0" izz="0.028"/>
    </inertial>
    <collision>
      <geometry><box size="0.28 0.1 0.09"/></geometry>
    </collision>
  </link>
  <link name="FL_hip">
    <inertial>
      <origin xyz="0 0.031 0" rpy="0 0 0"/>
      <mass value="0.54"/>
      <inertia ixx="0.000381" ixy="0" ixz="0" iyy="0.000358" iyz="0" izz="0.000355"/>
    </inertial>
    <collision>
      <origin xyz="0 0.031 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.04" length="0.04"/></geometry>
    </collision>
  </link>
  <joint name="FL_hip_joint" type="revolute">
    <parent link="trunk"/>
    <child link="FL_hip"/>
    <origin xyz="0.19 0.049 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.8" upper="0.8" effort="17" velocity="30"/>
    <dynamics damping="0.1" friction="0.05"/>
  </joint>
  <link name="FL_thigh">
    <inertial>
      <origin xyz="0 0 -0.063" rpy="0 0 0"/>
      <mass value="0.634"/>
      <inertia ixx="0.001983" ixy="0" ixz="0" iyy="0.002103" iyz="0" izz="0.000408"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.0945" rpy="0 0 0"/>
      <geometry><cylinder radius="0.016" length="0.189"/></geometry>
    </collision>
  </link>
  <joint name="FL_thigh_joint" type="revolute">
    <parent link="FL_hip"/>
    <child link="FL_thigh"/>
    <origin xyz="0.03 0.062 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-1.2" upper="2.6" effort="17" velocity="30"/>
    <dynamics damping="0.1" friction="0.05"/>
  </joint>
  <link name="FL_calf">
    <inertial>
      <origin xyz="0 0 -0.1" rpy="0 0 0"/>
      <mass value="0.13"/>
      <inertia ixx="0.00043" ixy="0" ixz="0" iyy="0.00043" iyz="0" izz="1e-05"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.088" rpy="0 0 0"/>
      <geometry><cylinder radius="0.01" length="0.176"/></geometry>
    </collision>
  </link>
  <joint name="FL_calf_joint" type="revolute">
    <parent link="FL_thigh"/>
    <child link="FL_calf"/>
    <origin xyz="0 0 -0.21" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.8" upper="-0.6" effort="26" velocity="30"/>
    <dynamics damping="0.1" friction="0.05"/>
  </joint>
  <link name="FL_foot">
    <collision>
      <geometry><sphere radius="0.02"/></geometry>
    </collision>
  </link>
  <joint name="FL_foot_fixed" type="fixed">
    <parent link="FL_calf"/>
    <child link="FL_foot"/>
    <origin xyz="0 0 -0.2" rpy="0 0 0"/>
  </joint>
  <link name="FR_hip">
    <inertial>
      <origin xyz="0 -0.031 0" rpy="0 0 0"/>
      <mass value="0.54"/>
      <inertia ixx="0.000381" ixy="0" ixz="0" iyy="0.000358" iyz="0" izz="0.000355"/>
    </inertial>
    <collision>
      <origin xyz="0 -0.031 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.04" length="0.04"/></geometry>
    </collision>
  </link>
  <joint name="FR_hip_joint" type="revolute">
    <parent link="trunk"/>
    <child link="FR_hip"/>
    <origin xyz="0.19 -0.049 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.8" upper="0.8" effort="17" velocity="30"/>
    <dynamics damping="0.1" friction="0.05"/>
  </joint>
  <link name="FR_thigh">
    <inertial>
      <origin xyz="0 0 -0.063" rpy="0 0 0"/>
      <mass value="0.634"/>
      <inertia ixx="0.001983" ixy="0" ixz="0" iyy="0.002103" iyz="0" izz="0.000408"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.0945" rpy="0 0 0"/>
      <geometry><cylinder radius="0.016" length="0.189"/></geometry>
    </collision>
  </link>
  <joint name="FR_thigh_joint" type="revolute">
    <parent link="FR_hip"/>
    <child link="FR_thigh"/>
    <origin xyz="0.03 -0.062 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-1.2" upper="2.6" effort="17" velocity="30"/>
    <dynamics damping="0.1" friction="0.05"/>
  </joint>
  <link name="FR_calf">
    <inertial>
      <origin xyz="0 0 -0.1" rpy="0 0 0"/>
      <mass value="0.13"/>
      <inertia ixx="0.00043" ixy="0" ixz="0" iyy="0.00043" iyz="0" izz="1e-05"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.088" rpy="0 0 0"/>
      <geometry><cylinder radius="0.01" length="0.176"/></geometry>
    </collision>
  </link>
  <joint name="FR_calf_joint" type="revolute">
    <parent link="FR_thigh"/>
    <child link="FR_calf"/>
    <origin xyz="0 0 -0.21" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.8" upper="-0.6" effort="26" velocity="30"/>
    <dynamics damping="0.1" friction="0.05"/>
  </joint>
  <link name="FR_foot">
    <collision>
      <geometry><sphere radius="0.02"/></geometry>
    </collision>
  </link>
  <joint name="FR_foot_fixed" type="fixed">
    <parent link="FR_calf"/>
    <child link="FR_foot"/>
    <origin xyz="0 0 -0.2" rpy="0 0 0"/>
  </joint>
  <link name="RL_hip">
    <inertial>
      <origin xyz="0 0.031 0" rpy="0 0 0"/>
      <mass value="0.54"/>
      <inertia ixx="0.000381" ixy="0" ixz="0" iyy="0.000358" iyz="0" izz="0.000355"/>
    </inertial>
    <collision>
      <origin xyz="0 0.031 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.04" length="0.04"/></geometry>
    </collision>
  </link>
  <joint name="RL_hip_joint" type="revolute">
    <parent link="trunk"/>
    <child link="RL_hip"/>
    <origin xyz="-0.19 0.049 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.8" upper="0.8" effort="17" velocity="30"/>
    <dynamics damping="0.1" friction="0.05"/>
  </joint>
  <link name="RL_thigh">
    <inertial>
      <origin xyz="0 0 -0.063" rpy="0 0 0"/>
      <mass value="0.634"/>
      <inertia ixx="0.001983" ixy="0" ixz="0" iyy="0.002103" iyz="0" izz="0.000408"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.0945" rpy="0 0 0"/>
      <geometry><cylinder radius="0.016" length="0.189"/></geometry>
    </collision>
  </link>
  <joint name="RL_thigh_joint" type="revolute">
    <parent link="RL_hip"/>
    <child link="RL_thigh"/>
    <origin xyz="-0.03 0.062 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.6" upper="1.2" effort="17" velocity="30"/>
    <dynamics damping="0.1" friction="0.05"/>
  </joint>
  <link name="RL_calf">
    <inertial>
      <origin xyz="0 0 -0.1" rpy="0 0 0"/>
      <mass value="0.13"/>
      <inertia ixx="0.00043" ixy="0" ixz="0" iyy="0.00043" iyz="0" izz="1e-05"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.088" rpy="0 0 0"/>
      <geometry><cylinder radius="0.01" length="0.176"/></geometry>
    </collision>
  </link>
  <joint name="RL_calf_joint" type="revolute">
    <parent link="RL_thigh"/>
    <child link="RL_calf"/>
    <origin xyz="0 0 -0.21" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0.6" upper="2.8" effort="26" velocity="30"/>
    <dynamics damping="0.1" friction="0.05"/>
  </joint>
  <link name="RL_foot">
    <collision>
      <geometry><sphere radius="0.02"/></geometry>
    </collision>
  </link>
  <joint name="RL_foot_fixed" type="fixed">
    <parent link="RL_calf"/>
    <child link="RL_foot"/>
    <origin xyz="0 0 -0.2" rpy="0 0 0"/>
  </joint>
  <link name="RR_hip">
    <inertial>
      <origin xyz="0 -0.031 0" rpy="0 0 0"/>
      <mass value="0.54"/>
      <inertia ixx="0.000381" ixy="0" ixz="0" iyy="0.000358" iyz="0" izz="0.000355"/>
    </inertial>
    <collision>
      <origin xyz="0 -0.031 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.04" length="0.04"/></geometry>
    </collision>
  </link>
  <joint name="RR_hip_joint" type="revolute">
    <parent link="trunk"/>
    <child link="RR_hip"/>
    <origin xyz="-0.19 -0.049 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.8" upper="0.8" effort="17" velocity="30"/>
    <dynamics damping="0.1" friction="0.05"/>
  </joint>
  <link name="RR_thigh">
    <inertial>
      <origin xyz="0 0 -0.063" rpy="0 0 0"/>
      <mass value="0.634"/>
      <inertia ixx="0.001983" ixy="0" ixz="0" iyy="0.002103" iyz="0" izz="0.000408"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.0945" rpy="0 0 0"/>
      <geometry><cylinder radius="0.016" length="0.189"/></geometry>
    </collision>
  </link>
  <joint name="RR_thigh_joint" type="revolute">
    <parent link="RR_hip"/>
    <child link="RR_thigh"/>
    <origin xyz="-0.03 -0.062 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.6" upper="1.2" effort="17" velocity="30"/>
    <dynamics damping="0.1" friction="0.05"/>
  </joint>
  <link name="RR_calf">
    <inertial>
      <origin xyz="0 0 -0.1" rpy="0 0 0"/>
      <mass value="0.13"/>
      <inertia ixx="0.00043" ixy="0" ixz="0" iyy="0.00043" iyz="0" izz="1e-05"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.088" rpy="0 0 0"/>
      <geometry><cylinder radius="0.01" length="0.176"/></geometry>
    </collision>
  </link>
  <joint name="RR_calf_joint" type="revolute">
    <parent link="RR_thigh"/>
    <child link="RR_calf"/>
    <origin xyz="0 0 -0.21" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0.6" upper="2.8" effort="26" velocity="30"/>
    <dynamics damping="0.1" friction="0.05"/>
  </joint>
  <link name="RR_foot">
    <collision>
      <geometry><sphere radius="0.02"/></geometry>
    </collision>
  </link>
  <joint name="RR_foot_fixed" type="fixed">
    <parent link="RR_calf"/>
    <child link="RR_foot"/>
    <origin xyz="0 0 -0.2" rpy="0 0 0"/>
  </joint>
</robot>
