<!--
  A heavy quadruped for the tests (written for this project, no meshes): 50.0 kg, thigh 0.30 m,
  calf 0.32 m, torque limits 80 / 80 / 120 N m. The built-in robot's joint conventions, knees
  backward, but the thigh joints sit 0.05 m inward (front backward, rear forward) of the
  abduction joints. A valid standing keyframe: the loader should take it.
-->
<mujoco model="heavy_50kg">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast"/>
  <default>
    <default class="robot">
      <geom contype="1" conaffinity="1" condim="3" friction="0.8 0.02 0.01" rgba="0.7 0.4 0.2 1"/>
      <joint type="hinge" damping="1.0" armature="0.05" frictionloss="0.2"/>
    </default>
  </default>

  <worldbody>
    <body name="trunk" pos="0 0 0.52" childclass="robot">
      <freejoint name="root"/>
      <inertial pos="0 0 0" mass="32.0" diaginertia="0.2667 1.393 1.487"/>
      <geom name="trunk_box" type="box" size="0.35 0.13 0.09"/>
      <site name="imu" pos="0 0 0" size="0.01"/>
      <camera name="depth" pos="0.36 0 0" fovy="58" xyaxes="0 -1 0 0.7071068 0 0.7071068"/>
      <body name="FL_hip" pos="0.33 0.12 0">
        <inertial pos="0 0.05 0" mass="1.8" diaginertia="0.003 0.004 0.003"/>
        <joint name="FL_hip_joint" axis="1 0 0" range="-0.7 0.7" actuatorfrcrange="-80 80"/>
        <geom type="cylinder" size="0.07 0.04" pos="0 0.05 0" quat="1 1 0 0" mass="0"/>
        <body name="FL_thigh" pos="-0.05 0.1 0">
          <inertial pos="0 0 -0.09" mass="2.2" diaginertia="0.0165 0.0165 0.001"/>
          <joint name="FL_thigh_joint" axis="0 1 0" range="-1.2 2.8" actuatorfrcrange="-80 80"/>
          <geom type="capsule" size="0.04" fromto="0 0 0 0 0 -0.27" mass="0"/>
          <body name="FL_calf" pos="0 0 -0.3">
            <inertial pos="0 0 -0.16" mass="0.5" diaginertia="0.0043 0.0043 0.0002"/>
            <joint name="FL_calf_joint" axis="0 1 0" range="-2.7 -0.5" actuatorfrcrange="-120 120"/>
            <geom type="capsule" size="0.025" fromto="0 0 0 0 0 -0.2816" mass="0"/>
            <geom name="FL_foot" type="sphere" size="0.03" pos="0 0 -0.32" mass="0" rgba="0.1 0.1 0.1 1"/>
          </body>
        </body>
      </body>
      <body name="FR_hip" pos="0.33 -0.12 0">
        <inertial pos="0 -0.05 0" mass="1.8" diaginertia="0.003 0.004 0.003"/>
        <joint name="FR_hip_joint" axis="1 0 0" range="-0.7 0.7" actuatorfrcrange="-80 80"/>
        <geom type="cylinder" size="0.07 0.04" pos="0 -0.05 0" quat="1 1 0 0" mass="0"/>
        <body name="FR_thigh" pos="-0.05 -0.1 0">
          <inertial pos="0 0 -0.09" mass="2.2" diaginertia="0.0165 0.0165 0.001"/>
          <joint name="FR_thigh_joint" axis="0 1 0" range="-1.2 2.8" actuatorfrcrange="-80 80"/>
          <geom type="capsule" size="0.04" fromto="0 0 0 0 0 -0.27" mass="0"/>
          <body name="FR_calf" pos="0 0 -0.3">
            <inertial pos="0 0 -0.16" mass="0.5" diaginertia="0.0043 0.0043 0.0002"/>
            <joint name="FR_calf_joint" axis="0 1 0" range="-2.7 -0.5" actuatorfrcrange="-120 120"/>
            <geom type="capsule" size="0.025" fromto="0 0 0 0 0 -0.2816" mass="0"/>
            <geom name="FR_foot" type="sphere" size="0.03" pos="0 0 -0.32" mass="0" rgba="0.1 0.1 0.1 1"/>
          </body>
        </body>
      </body>
      <body name="RL_hip" pos="-0.33 0.12 0">
        <inertial pos="0 0.05 0" mass="1.8" diaginertia="0.003 0.004 0.003"/>
        <joint name="RL_hip_joint" axis="1 0 0" range="-0.7 0.7" actuatorfrcrange="-80 80"/>
        <geom type="cylinder" size="0.07 0.04" pos="0 0.05 0" quat="1 1 0 0" mass="0"/>
        <body name="RL_thigh" pos="0.05 0.1 0">
          <inertial pos="0 0 -0.09" mass="2.2" diaginertia="0.0165 0.0165 0.001"/>
          <joint name="RL_thigh_joint" axis="0 1 0" range="-1.2 2.8" actuatorfrcrange="-80 80"/>
          <geom type="capsule" size="0.04" fromto="0 0 0 0 0 -0.27" mass="0"/>
          <body name="RL_calf" pos="0 0 -0.3">
            <inertial pos="0 0 -0.16" mass="0.5" diaginertia="0.0043 0.0043 0.0002"/>
            <joint name="RL_calf_joint" axis="0 1 0" range="-2.7 -0.5" actuatorfrcrange="-120 120"/>
            <geom type="capsule" size="0.025" fromto="0 0 0 0 0 -0.2816" mass="0"/>
            <geom name="RL_foot" type="sphere" size="0.03" pos="0 0 -0.32" mass="0" rgba="0.1 0.1 0.1 1"/>
          </body>
        </body>
      </body>
      <body name="RR_hip" pos="-0.33 -0.12 0">
        <inertial pos="0 -0.05 0" mass="1.8" diaginertia="0.003 0.004 0.003"/>
        <joint name="RR_hip_joint" axis="1 0 0" range="-0.7 0.7" actuatorfrcrange="-80 80"/>
        <geom type="cylinder" size="0.07 0.04" pos="0 -0.05 0" quat="1 1 0 0" mass="0"/>
        <body name="RR_thigh" pos="0.05 -0.1 0">
          <inertial pos="0 0 -0.09" mass="2.2" diaginertia="0.0165 0.0165 0.001"/>
          <joint name="RR_thigh_joint" axis="0 1 0" range="-1.2 2.8" actuatorfrcrange="-80 80"/>
          <geom type="capsule" size="0.04" fromto="0 0 0 0 0 -0.27" mass="0"/>
          <body name="RR_calf" pos="0 0 -0.3">
            <inertial pos="0 0 -0.16" mass="0.5" diaginertia="0.0043 0.0043 0.0002"/>
            <joint name="RR_calf_joint" axis="0 1 0" range="-2.7 -0.5" actuatorfrcrange="-120 120"/>
            <geom type="capsule" size="0.025" fromto="0 0 0 0 0 -0.2816" mass="0"/>
            <geom name="RR_foot" type="sphere" size="0.03" pos="0 0 -0.32" mass="0" rgba="0.1 0.1 0.1 1"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="FL_hip" joint="FL_hip_joint" ctrlrange="-80 80"/>
    <motor name="FL_thigh" joint="FL_thigh_joint" ctrlrange="-80 80"/>
    <motor name="FL_calf" joint="FL_calf_joint" ctrlrange="-120 120"/>
    <motor name="FR_hip" joint="FR_hip_joint" ctrlrange="-80 80"/>
    <motor name="FR_thigh" joint="FR_thigh_joint" ctrlrange="-80 80"/>
    <motor name="FR_calf" joint="FR_calf_joint" ctrlrange="-120 120"/>
    <motor name="RL_hip" joint="RL_hip_joint" ctrlrange="-80 80"/>
    <motor name="RL_thigh" joint="RL_thigh_joint" ctrlrange="-80 80"/>
    <motor name="RL_calf" joint="RL_calf_joint" ctrlrange="-120 120"/>
    <motor name="RR_hip" joint="RR_hip_joint" ctrlrange="-80 80"/>
    <motor name="RR_thigh" joint="RR_thigh_joint" ctrlrange="-80 80"/>
    <motor name="RR_calf" joint="RR_calf_joint" ctrlrange="-120 120"/>
  </actuator>

  <keyframe>
    <key name="home" qpos="0 0 0.494 1 0 0 0  0 0.75 -1.45  0 0.75 -1.45  0 0.75 -1.45  0 0.75 -1.45"/>
  </keyframe>
</mujoco>
