description: flat ground (mu 0.8), the paper's random commands, 120 s for drift over distance
terrain: flat
seeds: [0, 1, 2]
duration: 120.0
commands: {mode: random}
