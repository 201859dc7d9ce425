# Sized for a grasping-field VAE trained in <= 2 h on 2 CPU cores with --bf16. Same
# architecture as the paper, narrower (width 256, codes 128 + 128). Measured on fake data,
# 1 torch thread, bf16: ~8 grasps/s (busy shared machine), so 3500 steps x 16 grasps
# = 56k grasp samples ~ 1.9 h; re-measure on idle cores and scale `steps` to the budget.
inherit_from: default.yaml
model:
  object_dim: 128
  hand_latent_dim: 128
  encoder: {hidden_dim: 128}
  # xyz_scale 8 and no dropout: measured to fit the thin hand surface several times faster
  # in a short CPU run (overfit probe: object L1 1.5 vs 2.6 mm after 150 steps).
  decoder: {width: 256, skip_width: 512, xyz_scale: 8.0, dropout: 0.0}
data:
  object_points: 1024
  hand_points: 1024
  queries_per_grasp: 2048
  val_grasps: 64
train:
  epochs: null
  steps: 3500
  batch_size: 16
  lr: 5.0e-4
  log_every: 20
  val_every: 1000
  ckpt_every: 500
