# Shared keys of every preset. Schedules are fractions of the run length (total steps),
# so they scale to any run. Units: *_m keys are metres; the network works in the GF frame
# (metres x GF_SCALE, see model/config.py).
model:
  type: gf_vae            # gf_vae | baseline
  object_dim: 256         # object code
  hand_latent_dim: 256    # z_hand; decoder latent = [z_hand, object code]
  encoder:
    hidden_dim: 256       # ResNet-PointNet: point features 2 * hidden_dim wide
    num_blocks: 5
  decoder:
    branches: 1           # 1: one decoder for both SDFs; 2: one per SDF ("2De")
    width: 512
    num_layers: 8
    skip_layer: 4         # [latent, xyz] re-injected at the input of this layer
    skip_width: 1024      # input width there (layer 3 outputs skip_width - latent - 3)
    dropout: 0.2
    weight_norm: true
    num_parts: 6
    sdf_scale: 0.1        # GF units; sdf = sdf_scale * tanh(raw), > clamp 0.03
  regressor:              # baseline only
    widths: [512, 512, 512]
    dropout: 0.0
    orient_repr: rot6d    # rot6d | axis_angle
data:
  object_points: 3000     # encoder input points per cloud (subset of the stored P)
  hand_points: 3000
  queries_per_grasp: 20000
  rotate: true            # random rotation about the object centre (object frame origin)
  val_grasps: 256         # at most this many val grasps per validation
  train_shard_stride: 1   # train only on the shards whose number it divides (1: all)
train:
  epochs: 1300
  steps: null             # overrides epochs when set
  batch_size: 80          # grasps per step (all ranks together)
  lr: 1.0e-4
  lr_decay_at: 0.5        # fraction of the run
  lr_decay_factor: 0.5
  decoder_weight_decay: 1.0e-4   # paper: weight decay in the decoder (value not given)
  clamp_m: 0.01           # delta of the clamped L1, metres (0.03 GF units)
  num_workers: 0
  log_every: 10
  val_every: 2000
  ckpt_every: 1000
  init_from: null         # warm start: a checkpoint whose matching tensors are copied
  init_modules: null      # with init_from: copy only these top-level modules, e.g. [image_encoder]
losses:
  kl: {weight: 0.1, start: 0.1666667, ramp: 0.1666667}
  part: {weight: 0.1, start: 0.9230769}      # on for the last 1/13 (paper: 100 of 1300 epochs)
  mask_other_mesh: true                      # on until the contact loss starts
  penetration: {weight: 0.0, start: null}    # image model: sum max(-(sdf_h + sdf_o), 0)
  contact: {weight: 0.0, start: null, alpha: 0.005}
  vertices: {weight: 1.0}                    # baseline: L2 on hand vertices (GF units)
  params: {weight: 0.1}                      # baseline: L2 on hand_pose and betas
