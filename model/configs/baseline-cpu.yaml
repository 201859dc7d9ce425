# The paper's baseline (parameter-regressing VAE), CPU-sized like gf-grasp-cpu.
# Measured on fake data, bf16: ~17 grasps/s (1 thread), ~60 (2 threads): 12000 x 32 fits 2 h
# only with the real hand layer's cost added in; re-measure.
inherit_from: default.yaml
model:
  type: baseline
  object_dim: 128
  hand_latent_dim: 128
  encoder: {hidden_dim: 128}
  regressor: {widths: [256, 256, 256]}
data:
  object_points: 1024
  hand_points: 1024
  queries_per_grasp: 0    # the baseline is supervised on parameters and vertices
  rotate: true
  val_grasps: 64
train:
  epochs: null
  steps: 12000
  batch_size: 32
  lr: 5.0e-4
  log_every: 20
  val_every: 1000
  ckpt_every: 500
losses:
  part: {weight: 0.0}
