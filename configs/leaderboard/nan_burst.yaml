description: a 0.1 s burst of NaN readings (every IMU and encoder value) at 20 s
terrain: flat
seeds: [0, 1, 2]
duration: 60.0
commands: {mode: random}
faults:
  nan_at: 20.0
  nan_seconds: 0.1
