description: slippery ground (mu 0.2), straight runs as in the paper's data collection
terrain: slippery
seeds: [0, 1, 2]
duration: 120.0
commands: {mode: straight}
