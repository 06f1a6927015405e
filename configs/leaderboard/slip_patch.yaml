description: friction drops to 0.1 for 5 s mid-walk (from 25 s), straight run on flat ground
terrain: flat
seeds: [0, 1, 2]
duration: 60.0
commands: {mode: straight}
disturbances:
  slip_at: [25.0, 5.0]
  slip_friction: 0.1
