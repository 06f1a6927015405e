# optistate simulate config=configs/simulate.yaml  (key=value overrides still apply on top)
terrain: all        # flat | slippery | incline | rough | all
robot: builtin      # or a path to an MJCF quadruped
seconds: 3.0
seed: 0
depth: true
out: null
