# Sized for a grasping-field VAE trained in <= 2 h on 2 CPU cores with --bf16. Same
# architecture as the paper, narrower (width 256, codes 128 + 128). Measured on fake data,
# 1 torch thread, bf16: ~8 grasps/s (busy shared machine), so 3500 steps x 16 grasps
# = 56k grasp samples ~ 1.9 h; re-measure on idle cores and scale `steps` to the budget.
inherit_from: default.yaml
model:
  object_dim: 128
  hand_latent_dim: 128
  encoder: {hidden_dim: 128}
  # Fourier features of the query point (8 bands) and no dropout: measured on an overfit probe
  # (16 grasps, 150 steps): hand L1 2.7 mm / object 0.8 mm, against 4.3 / 2.6 mm for the plain
  # xyz input with dropout 0.2 — thin fingers need the higher-frequency input in a short run.
  decoder: {width: 256, skip_width: 512, fourier_bands: 8, dropout: 0.0}
data:
  object_points: 1024
  hand_points: 1024
  queries_per_grasp: 2048
  val_grasps: 64
train:
  epochs: null
  steps: 3500
  batch_size: 16
  lr: 1.0e-3
  log_every: 20
  val_every: 1000
  ckpt_every: 500
