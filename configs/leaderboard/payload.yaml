description: +20 % trunk mass (1.04 kg on the built-in robot's 5.20 kg trunk) in the simulation
  only; the estimators and the MPC keep the nominal model
terrain: flat
seeds: [0, 1, 2]
duration: 60.0
commands: {mode: random}
disturbances:
  # a fraction of the robot's whole mass: 0.2 x 5.204 kg trunk / 12.744 kg robot
  payload: 0.0817
