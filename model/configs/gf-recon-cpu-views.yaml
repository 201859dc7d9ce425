# The bundled gf-recon-v1 (scripts/train_bundled.sh step 4): GF+L at CPU size (gf-recon-cpu-l)
# trained on the extra views of `graspfield data add-views DATA --views 16` (17 images per
# training grasp instead of 1; validation and test keep the builder's view 0). Measured in
# session 4 (docs/MODEL_CARD.md, gf-recon): the earlier runs' fields read almost nothing from
# the image (a randomly initialised ResNet needs ~700+ steps before it reads even the hand
# pose), so their hand was a mean blob around the root and their object SDF, averaged over
# hand orientations, never went negative. Hence:
# - a linear joint head on the image code (21 root-relative joints, mean distance, weight 1):
#   a dense pose signal straight into the encoder (an MLP head died: no gradient at all);
# - 64-px crops, lr 2e-3: the settings under which an encoder-only probe started to read the
#   pose (~700 steps; at 128 px / lr 1e-3 the full model read nothing in 2,000 steps);
# - 512 queries per image (was 1024: the decoder dominates a CPU step);
# - the object SDF supervised at every query from the start (no other-mesh mask);
# - gradient clipping 1.0 and the pass-through clamp (session 3).
inherit_from: gf-recon-cpu-l.yaml
model:
  joint_head: {hidden: 0}
data:
  image_size: 64
  extra_views: true
  queries_per_grasp: 512
train:
  lr: 2.0e-3
  grad_clip: 1.0
  clamp_pass_through: true
  val_every: 1000
losses:
  mask_other_mesh: false
  joints: {weight: 1.0}
