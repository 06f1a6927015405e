<!--
  optistate-env built-in quadruped: a 12-DoF robot with the physical parameters of a Unitree Go1
  (public figures: 12.7 kg, hip offsets 0.1881 m x 0.04675 m, thigh offset 0.08 m, thigh and calf
  0.213 m, joint ranges and torque limits 23.7 / 23.7 / 35.55 N m as published for the Go1).
  Primitive collision geometry only; torque motors; an IMU site at the trunk origin and a depth
  camera at the front of the trunk pointing 45 degrees down (fovy 58 degrees, like a stereo depth
  module). Written for this project; no meshes.
-->
<mujoco model="optistate_quadruped">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast"/>

  <default>
    <default class="robot">
      <geom contype="1" conaffinity="1" condim="3" friction="0.8 0.02 0.01" rgba="0.25 0.27 0.3 1"/>
      <joint type="hinge" axis="0 1 0" damping="0.3" armature="0.01" frictionloss="0.1"/>
      <motor ctrlrange="-23.7 23.7"/>
      <default class="abduction">
        <joint axis="1 0 0" range="-0.863 0.863" actuatorfrcrange="-23.7 23.7"/>
        <motor ctrlrange="-23.7 23.7"/>
      </default>
      <default class="hip">
        <joint range="-0.686 4.501" actuatorfrcrange="-23.7 23.7"/>
        <motor ctrlrange="-23.7 23.7"/>
      </default>
      <default class="knee">
        <joint range="-2.818 -0.888" actuatorfrcrange="-35.55 35.55"/>
        <motor ctrlrange="-35.55 35.55"/>
      </default>
      <default class="collision">
        <geom group="0"/>
      </default>
      <default class="foot">
        <geom type="sphere" size="0.02" pos="0 0 -0.213" rgba="0.1 0.1 0.1 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="trunk" pos="0 0 0.30" childclass="robot">
      <freejoint name="root"/>
      <inertial pos="0.0223 0.002 -0.0005" mass="5.204" diaginertia="0.0168 0.0630 0.0717"/>
      <geom name="trunk_box" class="collision" type="box" size="0.19 0.047 0.057"/>
      <geom name="head" class="collision" type="box" size="0.03 0.045 0.04" pos="0.215 0 0" mass="0"/>
      <site name="imu" pos="0 0 0" size="0.01"/>
      <camera name="depth" pos="0.255 0 0.0" fovy="58" xyaxes="0 -1 0 0.7071068 0 0.7071068"/>
      <body name="FL_hip" pos="0.1881 0.04675 0">
        <inertial pos="-0.0049 0.0076 0" mass="0.680" diaginertia="0.000469 0.000734 0.000399"/>
        <joint name="FL_hip_joint" class="abduction"/>
        <geom class="collision" type="cylinder" size="0.046 0.02" pos="0 0.045 0" quat="1 1 0 0"/>
        <body name="FL_thigh" pos="0 0.08 0">
          <inertial pos="-0.0030 0.0193 -0.0305" mass="1.009" diaginertia="0.004787 0.004609 0.000709"/>
          <joint name="FL_thigh_joint" class="hip"/>
          <geom class="collision" type="capsule" size="0.017" fromto="0 0 0 0 0 -0.19"/>
          <body name="FL_calf" pos="0 0 -0.213">
            <inertial pos="0.0043 0.0010 -0.1462" mass="0.196" diaginertia="0.001498 0.001485 0.0000358"/>
            <joint name="FL_calf_joint" class="knee"/>
            <geom class="collision" type="capsule" size="0.011" fromto="0 0 0 0.01 0 -0.19"/>
            <geom name="FL_foot" class="foot"/>
          </body>
        </body>
      </body>
      <body name="FR_hip" pos="0.1881 -0.04675 0">
        <inertial pos="-0.0049 -0.0076 0" mass="0.680" diaginertia="0.000469 0.000734 0.000399"/>
        <joint name="FR_hip_joint" class="abduction"/>
        <geom class="collision" type="cylinder" size="0.046 0.02" pos="0 -0.045 0" quat="1 1 0 0"/>
        <body name="FR_thigh" pos="0 -0.08 0">
          <inertial pos="-0.0030 -0.0193 -0.0305" mass="1.009" diaginertia="0.004787 0.004609 0.000709"/>
          <joint name="FR_thigh_joint" class="hip"/>
          <geom class="collision" type="capsule" size="0.017" fromto="0 0 0 0 0 -0.19"/>
          <body name="FR_calf" pos="0 0 -0.213">
            <inertial pos="0.0043 0.0010 -0.1462" mass="0.196" diaginertia="0.001498 0.001485 0.0000358"/>
            <joint name="FR_calf_joint" class="knee"/>
            <geom class="collision" type="capsule" size="0.011" fromto="0 0 0 0.01 0 -0.19"/>
            <geom name="FR_foot" class="foot"/>
          </body>
        </body>
      </body>
      <body name="RL_hip" pos="-0.1881 0.04675 0">
        <inertial pos="0.0049 0.0076 0" mass="0.680" diaginertia="0.000469 0.000734 0.000399"/>
        <joint name="RL_hip_joint" class="abduction"/>
        <geom class="collision" type="cylinder" size="0.046 0.02" pos="0 0.045 0" quat="1 1 0 0"/>
        <body name="RL_thigh" pos="0 0.08 0">
          <inertial pos="-0.0030 0.0193 -0.0305" mass="1.009" diaginertia="0.004787 0.004609 0.000709"/>
          <joint name="RL_thigh_joint" class="hip"/>
          <geom class="collision" type="capsule" size="0.017" fromto="0 0 0 0 0 -0.19"/>
          <body name="RL_calf" pos="0 0 -0.213">
            <inertial pos="0.0043 0.0010 -0.1462" mass="0.196" diaginertia="0.001498 0.001485 0.0000358"/>
            <joint name="RL_calf_joint" class="knee"/>
            <geom class="collision" type="capsule" size="0.011" fromto="0 0 0 0.01 0 -0.19"/>
            <geom name="RL_foot" class="foot"/>
          </body>
        </body>
      </body>
      <body name="RR_hip" pos="-0.1881 -0.04675 0">
        <inertial pos="0.0049 -0.0076 0" mass="0.680" diaginertia="0.000469 0.000734 0.000399"/>
        <joint name="RR_hip_joint" class="abduction"/>
        <geom class="collision" type="cylinder" size="0.046 0.02" pos="0 -0.045 0" quat="1 1 0 0"/>
        <body name="RR_thigh" pos="0 -0.08 0">
          <inertial pos="-0.0030 -0.0193 -0.0305" mass="1.009" diaginertia="0.004787 0.004609 0.000709"/>
          <joint name="RR_thigh_joint" class="hip"/>
          <geom class="collision" type="capsule" size="0.017" fromto="0 0 0 0 0 -0.19"/>
          <body name="RR_calf" pos="0 0 -0.213">
            <inertial pos="0.0043 0.0010 -0.1462" mass="0.196" diaginertia="0.001498 0.001485 0.0000358"/>
            <joint name="RR_calf_joint" class="knee"/>
            <geom class="collision" type="capsule" size="0.011" fromto="0 0 0 0.01 0 -0.19"/>
            <geom name="RR_foot" class="foot"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="FL_hip" joint="FL_hip_joint" class="abduction"/>
    <motor name="FL_thigh" joint="FL_thigh_joint" class="hip"/>
    <motor name="FL_calf" joint="FL_calf_joint" class="knee"/>
    <motor name="FR_hip" joint="FR_hip_joint" class="abduction"/>
    <motor name="FR_thigh" joint="FR_thigh_joint" class="hip"/>
    <motor name="FR_calf" joint="FR_calf_joint" class="knee"/>
    <motor name="RL_hip" joint="RL_hip_joint" class="abduction"/>
    <motor name="RL_thigh" joint="RL_thigh_joint" class="hip"/>
    <motor name="RL_calf" joint="RL_calf_joint" class="knee"/>
    <motor name="RR_hip" joint="RR_hip_joint" class="abduction"/>
    <motor name="RR_thigh" joint="RR_thigh_joint" class="hip"/>
    <motor name="RR_calf" joint="RR_calf_joint" class="knee"/>
  </actuator>

  <keyframe>
    <key name="home" qpos="0 0 0.285 1 0 0 0  0 0.9 -1.8  0 0.9 -1.8  0 0.9 -1.8  0 0.9 -1.8"/>
  </keyframe>
</mujoco>
