# The CPU-budget recipe (docs/learning.md, "Training configs"); a complete config (every key
# is here, although a config file is merged group by group).
#   optistate train-gru config=configs/train_gru_tuned.yaml model.variant=no_vision
# Changes from the paper's recipe (configs/train_gru.yaml), measured on runs/gru_ds, no_vision,
# 4 x 128, batch 64, on this 2-core machine:
# - lr 1e-3 instead of 1e-5: after 600 steps the training loss is 0.0047 at 1e-3 and 0.064 at
#   1e-5 (from 0.40). The paper trained far longer than a CPU budget of minutes allows. Cosine
#   decay to 0 and gradient clipping keep it stable.
# - residual all (x̄ = x̂ + Δ): the KF's angles and angular rates are within a few mrad(/s);
#   predicting them outright to ~1 % of their range is 10-30x worse (2000-step runs: held-out
#   mean RMSE 0.157 with yaw-only residual, 0.037 with all residual; KF 0.079).
# - mu_head mlp: held-out Spearman of μ with |x̄ − x| 0.16 / 0.02 (seeds 0 / 1) with the
#   paper's shared head, 0.25 / 0.27 with its own MLP (runs/study/dataset, full, 1500 steps).
# - relative pose (x̂'s r_x, r_y, θz as offsets from the window's last tick; needs residual all):
#   nothing depends on where a trajectory started, so the model cannot learn one dataset's
#   drift. It is what the study's tables were made with (optistate reproduce trains every
#   variant from this file; for no_kf, which has no x̂, it sets relative_pose false and residual
#   none). The trade-off (docs/learning.md, Results): better on 9 of 12 components, worse mean
#   RMSE (0.041 against 0.029, mostly r_x); model.relative_pose=false gives the other.
# - standard normalisation: min/max lets a few outliers squeeze the residual targets (v_z
#   held-out RMSE 0.107 with min/max, 0.040 standardised, after 2000 steps).
seed: 0
threads: 1            # torch intra-op threads (null: torch's default)
workers: 1            # data-parallel workers on Ray Train (1: this process alone)
address: null         # workers>1: Ray cluster (null: RAY_ADDRESS; neither: a local Ray)
data:
  dataset: runs/gru_ds
  window: 10          # N ticks (5 ms each)
  test_per_terrain: 1 # held-out trajectories per terrain (the paper: one)
  split_seed: 0
  validation: null    # a dataset whose trajectories (all) are the validation split; then every
                      # trajectory of data.dataset trains (null: test_per_terrain of it per terrain)
model:
  variant: full       # full | no_kf | no_vision (full and no_kf need an encoded dataset)
  hidden: 128
  layers: 4
  contact: false      # also feed the gait's reference contact (4 columns)
  residual: all       # tuned (paper: auto = yaw only)
  relative_pose: true  # tuned (paper: false): x̂'s r_x, r_y, θz relative to the last tick
  normaliser: standard  # tuned (paper: minmax)
  dropout: 0.0
  mu_head: mlp        # tuned (paper: shared): μ from its own MLP on the detached GRU output
  mu_hidden: 64       # width of the mlp μ head
  base: optistate_kf  # the filter whose x̂ it reads: optistate_kf | linear_kf | inekf | plugin
optim:
  lr: 1.0e-03         # tuned (paper: 1e-5)
  weight_decay: 1.0e-05
  batch_size: 64
  steps: 8000
  scheduler: cosine   # tuned (paper: none)
  grad_clip: 1.0      # tuned (paper: none)
loss:
  mu: mse             # mse (the paper) | laplace (NLL |x̄ − x|/μ + log μ, x̄ detached)
  mu_weight: 1.0      # MSE(x̄, x) + mu_weight * (μ term), normalised units
  mu_calibration: 0.0 # last fraction of each training trajectory: windows train μ only
gate:                 # gru_gated's μ gate, fitted on the training split, kept in the checkpoint
  score: ratio        # ratio (μ over the base filter's σ) | mu
  quantile: 0.99      # threshold: this quantile of the training windows' gate score
logger:
  out: runs/train_gru_tuned
  exp_name: gru
  log_every: 100
  progress: true
checkpoint:
  dir: null           # null: logger.out; best.pt (lowest held-out loss) and last.pt
  eval_every: 1000
  eval_max_windows: null  # null: every held-out window
  patience: null      # stop after this many validations without a lower loss (null: never)
  resume: null        # a checkpoint to continue (same config, data and normaliser)
