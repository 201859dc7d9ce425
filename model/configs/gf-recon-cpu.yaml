# Single-image reconstruction GF (one decoder), sized for about 30 min on 2 CPU cores with
# --bf16: ResNet-18 at half width (base 32 channels, ~2.8 M parameters) on 128-px crops,
# decoder as gf-grasp-cpu (width 256, Fourier features, no dropout), 1024 query points
# per grasp. gf-recon-cpu-l (this + L) made the bundled gf-recon-v1 (scripts/train_bundled.sh).
inherit_from: default.yaml
model:
  type: gf_image
  image_dim: 256
  image_encoder: {base_width: 32, pretrained: null}
  known_object: null
  decoder: {branches: 1, width: 256, skip_width: 512, fourier_bands: 8, dropout: 0.0}
data:
  image_size: 128
  queries_per_grasp: 1024
  object_points: 1024
  augment: true
  val_grasps: 64
train:
  epochs: null
  steps: 3000
  batch_size: 16
  lr: 5.0e-4
  log_every: 20
  val_every: 500
  ckpt_every: 250
losses:
  kl: {weight: 0.0}
  part: {weight: 0.02, start: 0.5}
