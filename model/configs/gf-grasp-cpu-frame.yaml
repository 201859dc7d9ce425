# The CPU grasp field with an explicit hand frame (model/nets/decoder.py HandFrameHead,
# model/nets/frame_prior.py): the hand branch works in the wrist frame, a small conditional
# VAE learns p(frame | object). Measured on /work/data/small, 2 threads, bf16: val hand L1
# 2.16 mm after 200 steps, against 4.77 mm after 1,000 steps for gf-grasp-cpu (object-frame
# hand), whose hand L1 never fell below ~4.5 mm (docs/MODEL_CARD.md).
inherit_from: gf-grasp-cpu.yaml
model:
  encoder: {log_std_offset: -3.0}
  decoder: {hand_frame: true}
  frame_prior: {latent_dim: 16, hidden: 256}
losses:
  kl: {weight: 5.0e-5}
  part: {weight: 0.02, start: 0.25}
  frame: {weight: 0.1, kl: 1.0e-4}
  # Hand SDF = +delta at 512 random points of the hand box farther than 2 cm from the hand:
  # without it the posterior reconstructions at step 500 had negative blobs 7-15 cm from the
  # hand (largest component = the hand, median 3.6 mm from it; 5+ extra components).
  # Switched on after 10 % of the run, with pass-through clamping (train.clamp_pass_through):
  # from step 0 with the paper's clamp, the field went to "outside everywhere" by step 20
  # and stayed there (hand L1 7.5 mm = the all-outside value), its gradient cut by the clamp.
  free_space: {weight: 1.0, start: 0.1, points: 512, min_distance_m: 0.02}
train:
  clamp_pass_through: true
  steps: 2200
  val_every: 500
