<!--
  A short-legged Mini-Cheetah-class quadruped for the tests (written for this project, no
  meshes): 9.0 kg, thigh 0.21 m, calf 0.20 m, torque limits 17 / 17 / 26 N m. Unlike the built-in
  robot: thigh and knee turn about -y (the signs of both angles flipped), the knees point forward
  on the front legs and backward on the rear ones, and the thigh joints sit 0.03 m outward (front
  forward, rear backward) of the abduction joints. Its `home` keyframe is wrong on purpose: the
  legs folded, feet near the trunk (a lying pose). The loader should reject it and solve a stand.
  tests/assets/short_9kg.urdf is the same robot as URDF.
-->
<mujoco model="short_9kg">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast"/>
  <default>
    <default class="robot">
      <geom contype="1" conaffinity="1" condim="3" friction="0.8 0.02 0.01" rgba="0.6 0.6 0.6 1"/>
      <joint type="hinge" damping="0.1" armature="0.005" frictionloss="0.05"/>
    </default>
  </default>

  <worldbody>
    <body name="trunk" pos="0 0 0.32" childclass="robot">
      <freejoint name="root"/>
      <inertial pos="0 0 0" mass="3.8" diaginertia="0.00573 0.0274 0.028"/>
      <geom name="trunk_box" type="box" size="0.14 0.05 0.045"/>
      <site name="imu" pos="0 0 0" size="0.01"/>
      <camera name="depth" pos="0.15 0 0" fovy="58" xyaxes="0 -1 0 0.7071068 0 0.7071068"/>
      <body name="FL_hip" pos="0.19 0.049 0">
        <inertial pos="0 0.031 0" mass="0.54" diaginertia="0.000381 0.000358 0.000355"/>
        <joint name="FL_hip_joint" axis="1 0 0" range="-0.8 0.8" actuatorfrcrange="-17 17"/>
        <geom type="cylinder" size="0.04 0.02" pos="0 0.031 0" quat="1 1 0 0" mass="0"/>
        <body name="FL_thigh" pos="0.03 0.062 0">
          <inertial pos="0 0 -0.063" mass="0.634" diaginertia="0.001983 0.002103 0.000408"/>
          <joint name="FL_thigh_joint" axis="0 -1 0" range="-1.2 2.6" actuatorfrcrange="-17 17"/>
          <geom type="capsule" size="0.016" fromto="0 0 0 0 0 -0.189" mass="0"/>
          <body name="FL_calf" pos="0 0 -0.21">
            <inertial pos="0 0 -0.1" mass="0.13" diaginertia="0.00043 0.00043 1e-05"/>
            <joint name="FL_calf_joint" axis="0 -1 0" range="-2.8 -0.6" actuatorfrcrange="-26 26"/>
            <geom type="capsule" size="0.01" fromto="0 0 0 0 0 -0.176" mass="0"/>
            <geom name="FL_foot" type="sphere" size="0.02" pos="0 0 -0.2" mass="0" rgba="0.1 0.1 0.1 1"/>
          </body>
        </body>
      </body>
      <body name="FR_hip" pos="0.19 -0.049 0">
        <inertial pos="0 -0.031 0" mass="0.54" diaginertia="0.000381 0.000358 0.000355"/>
        <joint name="FR_hip_joint" axis="1 0 0" range="-0.8 0.8" actuatorfrcrange="-17 17"/>
        <geom type="cylinder" size="0.04 0.02" pos="0 -0.031 0" quat="1 1 0 0" mass="0"/>
        <body name="FR_thigh" pos="0.03 -0.062 0">
          <inertial pos="0 0 -0.063" mass="0.634" diaginertia="0.001983 0.002103 0.000408"/>
          <joint name="FR_thigh_joint" axis="0 -1 0" range="-1.2 2.6" actuatorfrcrange="-17 17"/>
          <geom type="capsule" size="0.016" fromto="0 0 0 0 0 -0.189" mass="0"/>
          <body name="FR_calf" pos="0 0 -0.21">
            <inertial pos="0 0 -0.1" mass="0.13" diaginertia="0.00043 0.00043 1e-05"/>
            <joint name="FR_calf_joint" axis="0 -1 0" range="-2.8 -0.6" actuatorfrcrange="-26 26"/>
            <geom type="capsule" size="0.01" fromto="0 0 0 0 0 -0.176" mass="0"/>
            <geom name="FR_foot" type="sphere" size="0.02" pos="0 0 -0.2" mass="0" rgba="0.1 0.1 0.1 1"/>
          </body>
        </body>
      </body>
      <body name="RL_hip" pos="-0.19 0.049 0">
        <inertial pos="0 0.031 0" mass="0.54" diaginertia="0.000381 0.000358 0.000355"/>
        <joint name="RL_hip_joint" axis="1 0 0" range="-0.8 0.8" actuatorfrcrange="-17 17"/>
        <geom type="cylinder" size="0.04 0.02" pos="0 0.031 0" quat="1 1 0 0" mass="0"/>
        <body name="RL_thigh" pos="-0.03 0.062 0">
          <inertial pos="0 0 -0.063" mass="0.634" diaginertia="0.001983 0.002103 0.000408"/>
          <joint name="RL_thigh_joint" axis="0 -1 0" range="-2.6 1.2" actuatorfrcrange="-17 17"/>
          <geom type="capsule" size="0.016" fromto="0 0 0 0 0 -0.189" mass="0"/>
          <body name="RL_calf" pos="0 0 -0.21">
            <inertial pos="0 0 -0.1" mass="0.13" diaginertia="0.00043 0.00043 1e-05"/>
            <joint name="RL_calf_joint" axis="0 -1 0" range="0.6 2.8" actuatorfrcrange="-26 26"/>
            <geom type="capsule" size="0.01" fromto="0 0 0 0 0 -0.176" mass="0"/>
            <geom name="RL_foot" type="sphere" size="0.02" pos="0 0 -0.2" mass="0" rgba="0.1 0.1 0.1 1"/>
          </body>
        </body>
      </body>
      <body name="RR_hip" pos="-0.19 -0.049 0">
        <inertial pos="0 -0.031 0" mass="0.54" diaginertia="0.000381 0.000358 0.000355"/>
        <joint name="RR_hip_joint" axis="1 0 0" range="-0.8 0.8" actuatorfrcrange="-17 17"/>
        <geom type="cylinder" size="0.04 0.02" pos="0 -0.031 0" quat="1 1 0 0" mass="0"/>
        <body name="RR_thigh" pos="-0.03 -0.062 0">
          <inertial pos="0 0 -0.063" mass="0.634" diaginertia="0.001983 0.002103 0.000408"/>
          <joint name="RR_thigh_joint" axis="0 -1 0" range="-2.6 1.2" actuatorfrcrange="-17 17"/>
          <geom type="capsule" size="0.016" fromto="0 0 0 0 0 -0.189" mass="0"/>
          <body name="RR_calf" pos="0 0 -0.21">
            <inertial pos="0 0 -0.1" mass="0.13" diaginertia="0.00043 0.00043 1e-05"/>
            <joint name="RR_calf_joint" axis="0 -1 0" range="0.6 2.8" actuatorfrcrange="-26 26"/>
            <geom type="capsule" size="0.01" fromto="0 0 0 0 0 -0.176" mass="0"/>
            <geom name="RR_foot" type="sphere" size="0.02" pos="0 0 -0.2" mass="0" rgba="0.1 0.1 0.1 1"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="FL_hip" joint="FL_hip_joint" ctrlrange="-17 17"/>
    <motor name="FL_thigh" joint="FL_thigh_joint" ctrlrange="-17 17"/>
    <motor name="FL_calf" joint="FL_calf_joint" ctrlrange="-26 26"/>
    <motor name="FR_hip" joint="FR_hip_joint" ctrlrange="-17 17"/>
    <motor name="FR_thigh" joint="FR_thigh_joint" ctrlrange="-17 17"/>
    <motor name="FR_calf" joint="FR_calf_joint" ctrlrange="-26 26"/>
    <motor name="RL_hip" joint="RL_hip_joint" ctrlrange="-17 17"/>
    <motor name="RL_thigh" joint="RL_thigh_joint" ctrlrange="-17 17"/>
    <motor name="RL_calf" joint="RL_calf_joint" ctrlrange="-26 26"/>
    <motor name="RR_hip" joint="RR_hip_joint" ctrlrange="-17 17"/>
    <motor name="RR_thigh" joint="RR_thigh_joint" ctrlrange="-17 17"/>
    <motor name="RR_calf" joint="RR_calf_joint" ctrlrange="-26 26"/>
  </actuator>

  <keyframe>
    <key name="home" qpos="0 0 0.09 1 0 0 0  0 2.0 -2.7  0 2.0 -2.7  0 -2.0 2.7  0 -2.0 2.7"/>
  </keyframe>
</mujoco>
