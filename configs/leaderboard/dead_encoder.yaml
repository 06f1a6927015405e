description: the front-left knee encoder dead (holding its last angle, rate 0) for 0.5 s at 20 s
terrain: flat
seeds: [0, 1, 2]
duration: 60.0
commands: {mode: random}
faults:
  encoder_dead_at: 20.0
  encoder_dead_joint: 2
  encoder_dead_seconds: 0.5
