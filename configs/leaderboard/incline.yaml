description: incline courses (about 10 degrees up and down, repeating along x), straight runs
terrain: incline
seeds: [0, 1, 2]
duration: 120.0
commands: {mode: straight}
