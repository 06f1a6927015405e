description: rough, compliant height field around the robot, the paper's random commands
terrain: rough
seeds: [0, 1, 2]
duration: 120.0
commands: {mode: random}
