<!--
  A small quadruped for the tests (written for this project, no meshes): 5.0 kg, thigh and calf
  0.14 m, torque limits 6 / 6 / 10 N m (hip abduction / hip flexion / knee). The built-in robot's
  conventions (thigh and knee about +y, knees pointing backward on every leg) and a valid
  standing keyframe: the loader should take the keyframe.
-->
<mujoco model="small_5kg">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast"/>
  <default>
    <default class="robot">
      <geom contype="1" conaffinity="1" condim="3" friction="0.8 0.02 0.01" rgba="0.3 0.5 0.7 1"/>
      <joint type="hinge" damping="0.05" armature="0.003" frictionloss="0.02"/>
    </default>
  </default>

  <worldbody>
    <body name="trunk" pos="0 0 0.22" childclass="robot">
      <freejoint name="root"/>
      <inertial pos="0 0 0" mass="2.8" diaginertia="0.00291 0.0162 0.017"/>
      <geom name="trunk_box" type="box" size="0.13 0.045 0.035"/>
      <site name="imu" pos="0 0 0" size="0.01"/>
      <camera name="depth" pos="0.14 0 0" fovy="58" xyaxes="0 -1 0 0.7071068 0 0.7071068"/>
      <body name="FL_hip" pos="0.12 0.035 0">
        <inertial pos="0 0.0225 0" mass="0.18" diaginertia="0.0001 0.00012 0.0001"/>
        <joint name="FL_hip_joint" axis="1 0 0" range="-0.8 0.8" actuatorfrcrange="-6 6"/>
        <geom type="cylinder" size="0.025 0.015" pos="0 0.0225 0" quat="1 1 0 0" mass="0"/>
        <body name="FL_thigh" pos="0 0.045 0">
          <inertial pos="0 0 -0.042" mass="0.25" diaginertia="0.00041 0.00041 3e-05"/>
          <joint name="FL_thigh_joint" axis="0 1 0" range="-1 3" actuatorfrcrange="-6 6"/>
          <geom type="capsule" size="0.012" fromto="0 0 0 0 0 -0.126" mass="0"/>
          <body name="FL_calf" pos="0 0 -0.14">
            <inertial pos="0 0 -0.07" mass="0.12" diaginertia="0.0002 0.0002 1e-05"/>
            <joint name="FL_calf_joint" axis="0 1 0" range="-2.6 -0.6" actuatorfrcrange="-10 10"/>
            <geom type="capsule" size="0.008" fromto="0 0 0 0 0 -0.1232" mass="0"/>
            <geom name="FL_foot" type="sphere" size="0.015" pos="0 0 -0.14" mass="0" rgba="0.1 0.1 0.1 1"/>
          </body>
        </body>
      </body>
      <body name="FR_hip" pos="0.12 -0.035 0">
        <inertial pos="0 -0.0225 0" mass="0.18" diaginertia="0.0001 0.00012 0.0001"/>
        <joint name="FR_hip_joint" axis="1 0 0" range="-0.8 0.8" actuatorfrcrange="-6 6"/>
        <geom type="cylinder" size="0.025 0.015" pos="0 -0.0225 0" quat="1 1 0 0" mass="0"/>
        <body name="FR_thigh" pos="0 -0.045 0">
          <inertial pos="0 0 -0.042" mass="0.25" diaginertia="0.00041 0.00041 3e-05"/>
          <joint name="FR_thigh_joint" axis="0 1 0" range="-1 3" actuatorfrcrange="-6 6"/>
          <geom type="capsule" size="0.012" fromto="0 0 0 0 0 -0.126" mass="0"/>
          <body name="FR_calf" pos="0 0 -0.14">
            <inertial pos="0 0 -0.07" mass="0.12" diaginertia="0.0002 0.0002 1e-05"/>
            <joint name="FR_calf_joint" axis="0 1 0" range="-2.6 -0.6" actuatorfrcrange="-10 10"/>
            <geom type="capsule" size="0.008" fromto="0 0 0 0 0 -0.1232" mass="0"/>
            <geom name="FR_foot" type="sphere" size="0.015" pos="0 0 -0.14" mass="0" rgba="0.1 0.1 0.1 1"/>
          </body>
        </body>
      </body>
      <body name="RL_hip" pos="-0.12 0.035 0">
        <inertial pos="0 0.0225 0" mass="0.18" diaginertia="0.0001 0.00012 0.0001"/>
        <joint name="RL_hip_joint" axis="1 0 0" range="-0.8 0.8" actuatorfrcrange="-6 6"/>
        <geom type="cylinder" size="0.025 0.015" pos="0 0.0225 0" quat="1 1 0 0" mass="0"/>
        <body name="RL_thigh" pos="0 0.045 0">
          <inertial pos="0 0 -0.042" mass="0.25" diaginertia="0.00041 0.00041 3e-05"/>
          <joint name="RL_thigh_joint" axis="0 1 0" range="-1 3" actuatorfrcrange="-6 6"/>
          <geom type="capsule" size="0.012" fromto="0 0 0 0 0 -0.126" mass="0"/>
          <body name="RL_calf" pos="0 0 -0.14">
            <inertial pos="0 0 -0.07" mass="0.12" diaginertia="0.0002 0.0002 1e-05"/>
            <joint name="RL_calf_joint" axis="0 1 0" range="-2.6 -0.6" actuatorfrcrange="-10 10"/>
            <geom type="capsule" size="0.008" fromto="0 0 0 0 0 -0.1232" mass="0"/>
            <geom name="RL_foot" type="sphere" size="0.015" pos="0 0 -0.14" mass="0" rgba="0.1 0.1 0.1 1"/>
          </body>
        </body>
      </body>
      <body name="RR_hip" pos="-0.12 -0.035 0">
        <inertial pos="0 -0.0225 0" mass="0.18" diaginertia="0.0001 0.00012 0.0001"/>
        <joint name="RR_hip_joint" axis="1 0 0" range="-0.8 0.8" actuatorfrcrange="-6 6"/>
        <geom type="cylinder" size="0.025 0.015" pos="0 -0.0225 0" quat="1 1 0 0" mass="0"/>
        <body name="RR_thigh" pos="0 -0.045 0">
          <inertial pos="0 0 -0.042" mass="0.25" diaginertia="0.00041 0.00041 3e-05"/>
          <joint name="RR_thigh_joint" axis="0 1 0" range="-1 3" actuatorfrcrange="-6 6"/>
          <geom type="capsule" size="0.012" fromto="0 0 0 0 0 -0.126" mass="0"/>
          <body name="RR_calf" pos="0 0 -0.14">
            <inertial pos="0 0 -0.07" mass="0.12" diaginertia="0.0002 0.0002 1e-05"/>
            <joint name="RR_calf_joint" axis="0 1 0" range="-2.6 -0.6" actuatorfrcrange="-10 10"/>
            <geom type="capsule" size="0.008" fromto="0 0 0 0 0 -0.1232" mass="0"/>
            <geom name="RR_foot" type="sphere" size="0.015" pos="0 0 -0.14" mass="0" rgba="0.1 0.1 0.1 1"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="FL_hip" joint="FL_hip_joint" ctrlrange="-6 6"/>
    <motor name="FL_thigh" joint="FL_thigh_joint" ctrlrange="-6 6"/>
    <motor name="FL_calf" joint="FL_calf_joint" ctrlrange="-10 10"/>
    <motor name="FR_hip" joint="FR_hip_joint" ctrlrange="-6 6"/>
    <motor name="FR_thigh" joint="FR_thigh_joint" ctrlrange="-6 6"/>
    <motor name="FR_calf" joint="FR_calf_joint" ctrlrange="-10 10"/>
    <motor name="RL_hip" joint="RL_hip_joint" ctrlrange="-6 6"/>
    <motor name="RL_thigh" joint="RL_thigh_joint" ctrlrange="-6 6"/>
    <motor name="RL_calf" joint="RL_calf_joint" ctrlrange="-10 10"/>
    <motor name="RR_hip" joint="RR_hip_joint" ctrlrange="-6 6"/>
    <motor name="RR_thigh" joint="RR_thigh_joint" ctrlrange="-6 6"/>
    <motor name="RR_calf" joint="RR_calf_joint" ctrlrange="-10 10"/>
  </actuator>

  <keyframe>
    <key name="home" qpos="0 0 0.21 1 0 0 0  0 0.8 -1.6  0 0.8 -1.6  0 0.8 -1.6  0 0.8 -1.6"/>
  </keyframe>
</mujoco>
