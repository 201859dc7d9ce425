# gf-grasp-cpu-frame3 with a skeleton-aware part head (session 7). Measured on the default
# set: every earlier run's part accuracy sat at the level of a nearest-neighbour classifier
# that reads only the query's wrist-frame position (80 % val), and a 5x part weight or an
# MLP part head did not move it (runs/probe7: 81.3-81.4 %). The part labels need the finger
# pose. Here a joint head regresses the 21 hand keypoints from the decoder latent
# (supervised, `losses.joints`, mean keypoint distance in the hand frame), and the part MLP
# reads the query's distances to the 20 bones next to the decoder's last hidden features.
# The joint loss also pulls the finger pose into the hand latent. Trained warm-started from
# a frame3 run: --set train.init_from=runs/gf-grasp-v4/last.safetensors (scripts/train_bundled.sh).
inherit_from: gf-grasp-cpu-frame3.yaml
model:
  decoder: {part_joints: true, part_hidden: 128}
losses:
  part: {weight: 0.1, start: 0.0}
  joints: {weight: 3.0}
train:
  steps: 4000
  lr_decay_at: 0.6
  lr_decay_factor: 0.2
  val_every: 500
