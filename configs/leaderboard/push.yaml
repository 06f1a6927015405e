description: random horizontal pushes on the trunk (0.3 m/s of the whole robot over 0.1 s, every
  3-6 s, in stance and swing alike) on flat ground
terrain: flat
seeds: [0, 1, 2]
duration: 60.0
commands: {mode: random}
disturbances:
  push_every: [3.0, 6.0]
  push_speed: 0.3
  push_duration: 0.1
  push_start: 2.0
