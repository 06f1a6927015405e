# optistate train-vit config=configs/train_vit.yaml dataset=runs/dataset [key=value ...]
# The ViT depth autoencoder of the paper (§II-E). Overrides: dotted (optim.lr=1e-4) or flat
# (lr=1e-4) where the name belongs to one group only. These are the trainer's defaults
# (trainers/train_vit.py: TRAIN_VIT_DEFAULTS; a test keeps the two equal).
seed: 0
out: runs/vit            # checkpoints, PNGs, summary.json, logs/
threads: null            # torch intra-op threads (null: torch's default)
device: cpu

data:
  dataset: null          # a folder made by `optistate collect` (required)
  test_per_terrain: 1    # validation trajectories held out per terrain (split by trajectory)
  split_seed: 0
  batch_size: 32
  max_range: 5.0         # m mapped to 1.0 (the camera's max range); missing pixels stay 0
  augment: true          # training only: rotation, horizontal flip, zoom
  rotation_deg: 10.0
  flip_p: 0.5
  zoom: [0.9, 1.1]
  val_max_frames: 512    # validation frames (evenly spaced) scored each epoch

model:                   # the paper's: patch 16, embedding 128, depth 4, 4 heads, MLP ratio 4
  img_size: 224
  patch_size: 16
  in_chans: 1
  embed_dim: 128         # = the latent's dimension
  depth: 4
  num_heads: 4
  mlp_ratio: 4.0
  decoder_embed_dim: 128
  decoder_depth: 4
  decoder_num_heads: 4

optim:                   # AdamW as in the paper
  lr: 4.0e-4
  weight_decay: 0.1      # weight matrices only (not biases, norms)
  betas: [0.9, 0.95]
  epochs: 10
  max_steps: null        # stop after this many optimiser steps (smoke runs)
  grad_clip: 1.0         # max gradient norm (null: off)

loss:
  type: mse              # between the (augmented) input and its reconstruction

logger:                  # TorchRL CSVLogger under out/logs/
  exp_name: train_vit
  log_every: 1
  progress: true
  recon_frames: 4        # validation frames in reconstructions.png

checkpoint:
  best: best.pt          # lowest validation loss
  last: last.pt
