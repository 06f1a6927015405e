# optistate leaderboard: the scenario suite. Results record this version and every scenario's
# settings; results of another version are refused for comparison. Change any scenario's
# settings (or add or remove one): raise the version.
version: "1"
name: optistate-leaderboard
robot: null          # null: the built-in robot (a path: an MJCF/URDF quadruped)
# One file a scenario, <name>.yaml beside this one, in table order.
scenarios:
  - flat
  - slippery
  - incline
  - rough
  - push
  - payload
  - slip_patch
  - imu_bias
  - dead_encoder
  - nan_burst
