# Train the OptiState GRU estimator with the paper's hyper-parameters (§II-E):
# Adam, lr 1e-5, weight decay 1e-5, batch 64, 4 layers x 128, window 10, min/max to [0, 1].
#   optistate train-gru config=configs/train_gru.yaml model.variant=no_vision
# Equal to trainers.train_gru.DEFAULTS (tests/learning checks it). docs/learning.md explains
# every setting; configs/train_gru_tuned.yaml is the CPU-budget variant.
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
  residual: auto      # auto (= yaw with x̂, none without) | none | yaw | all
  relative_pose: false  # x̂'s r_x, r_y, θz as offsets from the window's last tick (residual all)
  normaliser: minmax  # minmax ([0, 1], the paper) | standard
  dropout: 0.0
  mu_head: shared     # shared (the paper: one linear head) | mlp (own MLP, detached input)
  mu_hidden: 64       # width of the mlp μ head
  base: optistate_kf  # the filter whose x̂ it reads: optistate_kf | linear_kf | inekf | plugin
optim:
  lr: 1.0e-05
  weight_decay: 1.0e-05
  batch_size: 64
  steps: 20000
  scheduler: none     # none | cosine
  grad_clip: null     # max gradient norm
loss:
  mu: mse             # mse (the paper) | laplace (NLL |x̄ − x|/μ + log μ, x̄ detached)
  mu_weight: 1.0      # MSE(x̄, x) + mu_weight * (μ term), normalised units
  mu_calibration: 0.0 # last fraction of each training trajectory: windows train μ only
gate:                 # gru_gated's μ gate, fitted on the training split, kept in the checkpoint
  score: ratio        # ratio (μ over the base filter's σ) | mu
  quantile: 0.99      # threshold: this quantile of the training windows' gate score
logger:
  out: runs/train_gru # CSV logs in {out}/{exp_name}/, metrics.json in {out}
  exp_name: gru
  log_every: 100
  progress: true
checkpoint:
  dir: null           # null: logger.out; best.pt (lowest held-out loss) and last.pt
  eval_every: 1000
  eval_max_windows: null  # null: every held-out window
  patience: null      # stop after this many validations without a lower loss (null: never)
  resume: null        # a checkpoint to continue (same config, data and normaliser)
