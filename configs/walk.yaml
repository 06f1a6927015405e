# optistate walk config=configs/walk.yaml: the trotting check of the locomotion milestone
terrain: all        # flat | slippery | incline | rough | all
robot: builtin
seconds: 30.0
seed: 0
command: random     # random | straight | [vx, vy, yaw_rate]
out: null
