# Single-image hand-object reconstruction, the paper's GF (one decoder for both SDFs), paper
# sizes (appendix): ResNet-18 -> 256-d code, decoder 8 x 512 with the latent re-injected at
# layer 4, 1300 epochs (part loss for the last 100), Adam 1e-4 halved at half. Points are in
# the camera frame relative to the hand root (wrist), metres x GF_SCALE.
# ImageNet weights (the paper's start) from a local file only:
#   --set model.image_encoder.pretrained=/path/resnet18.safetensors  (or a weights-only .pth)
inherit_from: default.yaml
model:
  type: gf_image          # model/nets/image.py
  image_dim: 256
  image_encoder: {base_width: 64, pretrained: null}
  known_object: null      # the FHB setting: gf-recon-known-object-paper.yaml
  decoder: {branches: 1}
data:
  image_size: 256         # side of the square crop around hand and object, pixels
  queries_per_grasp: 20000
  object_points: 3000     # read for every item (the known-object variant's input)
  augment: true           # crop scale/centre jitter, colour jitter, blur; random view
  val_grasps: 256
train:
  epochs: 1300
  batch_size: 80
losses:
  kl: {weight: 0.0}       # no posterior in the image model
