<!--
  A second quadruped for the tests, deliberately unlike the built-in one: ANYmal-style names
  (LF/RF/LH/RH legs, HAA/HFE/KFE joints), bodies listed in another order, angles in degrees,
  knees in an X configuration, heavier and longer legs, position actuators instead of torque
  motors, and no IMU site or camera (the loader adds them).
-->
<mujoco model="anymal_like">
  <compiler angle="degree"/>
  <option timestep="0.001"/>
  <default>
    <joint damping="0.5" armature="0.02"/>
    <geom condim="3" rgba="0.8 0.5 0.2 1"/>
  </default>
  <worldbody>
    <body name="base" pos="0 0 0.6">
      <freejoint/>
      <geom name="base_box" type="box" size="0.3 0.12 0.08" mass="14"/>
      <body name="LH_HIP" pos="-0.277 0.116 0">
        <joint name="LH_HAA" axis="1 0 0" range="-40 40"/>
        <geom type="cylinder" size="0.05 0.04" quat="0.7071068 0 0.7071068 0" mass="1.4"/>
        <body name="LH_THIGH" pos="-0.060 0.090 0">
          <joint name="LH_HFE" axis="0 1 0" range="-80 80"/>
          <geom type="capsule" size="0.03" fromto="0 0 0 0 0 -0.25" mass="1.6"/>
          <body name="LH_SHANK" pos="0 0 -0.25">
            <joint name="LH_KFE" axis="0 1 0" range="10 150"/>
            <geom type="capsule" size="0.02" fromto="0 0 0 0 0 -0.25" mass="0.4"/>
            <geom name="LH_FOOT" type="sphere" size="0.03" pos="0 0 -0.27" mass="0.1"/>
          </body>
        </body>
      </body>
      <body name="RF_HIP" pos="0.277 -0.116 0">
        <joint name="RF_HAA" axis="1 0 0" range="-40 40"/>
        <geom type="cylinder" size="0.05 0.04" quat="0.7071068 0 0.7071068 0" mass="1.4"/>
        <body name="RF_THIGH" pos="0.060 -0.090 0">
          <joint name="RF_HFE" axis="0 1 0" range="-80 80"/>
          <geom type="capsule" size="0.03" fromto="0 0 0 0 0 -0.25" mass="1.6"/>
          <body name="RF_SHANK" pos="0 0 -0.25">
            <joint name="RF_KFE" axis="0 1 0" range="-150 -10"/>
            <geom type="capsule" size="0.02" fromto="0 0 0 0 0 -0.25" mass="0.4"/>
            <geom name="RF_FOOT" type="sphere" size="0.03" pos="0 0 -0.27" mass="0.1"/>
          </body>
        </body>
      </body>
      <body name="LF_HIP" pos="0.277 0.116 0">
        <joint name="LF_HAA" axis="1 0 0" range="-40 40"/>
        <geom type="cylinder" size="0.05 0.04" quat="0.7071068 0 0.7071068 0" mass="1.4"/>
        <body name="LF_THIGH" pos="0.060 0.090 0">
          <joint name="LF_HFE" axis="0 1 0" range="-80 80"/>
          <geom type="capsule" size="0.03" fromto="0 0 0 0 0 -0.25" mass="1.6"/>
          <body name="LF_SHANK" pos="0 0 -0.25">
            <joint name="LF_KFE" axis="0 1 0" range="-150 -10"/>
            <geom type="capsule" size="0.02" fromto="0 0 0 0 0 -0.25" mass="0.4"/>
            <geom name="LF_FOOT" type="sphere" size="0.03" pos="0 0 -0.27" mass="0.1"/>
          </body>
        </body>
      </body>
      <body name="RH_HIP" pos="-0.277 -0.116 0">
        <joint name="RH_HAA" axis="1 0 0" range="-40 40"/>
        <geom type="cylinder" size="0.05 0.04" quat="0.7071068 0 0.7071068 0" mass="1.4"/>
        <body name="RH_THIGH" pos="-0.060 -0.090 0">
          <joint name="RH_HFE" axis="0 1 0" range="-80 80"/>
          <geom type="capsule" size="0.03" fromto="0 0 0 0 0 -0.25" mass="1.6"/>
          <body name="RH_SHANK" pos="0 0 -0.25">
            <joint name="RH_KFE" axis="0 1 0" range="10 150"/>
            <geom type="capsule" size="0.02" fromto="0 0 0 0 0 -0.25" mass="0.4"/>
            <geom name="RH_FOOT" type="sphere" size="0.03" pos="0 0 -0.27" mass="0.1"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="LH_HAA_act" joint="LH_HAA" kp="80" forcerange="-40 40"/>
    <position name="LH_HFE_act" joint="LH_HFE" kp="80" forcerange="-40 40"/>
    <position name="LH_KFE_act" joint="LH_KFE" kp="80" forcerange="-40 40"/>
    <position name="RF_HAA_act" joint="RF_HAA" kp="80" forcerange="-40 40"/>
    <position name="RF_HFE_act" joint="RF_HFE" kp="80" forcerange="-40 40"/>
    <position name="RF_KFE_act" joint="RF_KFE" kp="80" forcerange="-40 40"/>
    <position name="LF_HAA_act" joint="LF_HAA" kp="80" forcerange="-40 40"/>
    <position name="LF_HFE_act" joint="LF_HFE" kp="80" forcerange="-40 40"/>
    <position name="LF_KFE_act" joint="LF_KFE" kp="80" forcerange="-40 40"/>
    <position name="RH_HAA_act" joint="RH_HAA" kp="80" forcerange="-40 40"/>
    <position name="RH_HFE_act" joint="RH_HFE" kp="80" forcerange="-40 40"/>
    <position name="RH_KFE_act" joint="RH_KFE" kp="80" forcerange="-40 40"/>
  </actuator>
</mujoco>
