description: an IMU bias step at 20 s (accelerometer +0.5, +0.5, 0 m/s^2; gyro +0.02 rad/s in
  yaw), staying to the end
terrain: flat
seeds: [0, 1, 2]
duration: 60.0
commands: {mode: random}
faults:
  imu_bias_at: 20.0
  imu_bias: [0.5, 0.5, 0.0]
  gyro_bias: [0.0, 0.0, 0.02]
