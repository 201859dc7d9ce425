# Known object (the paper's FHB setting), paper sizes: ResNet-18 -> 128-d hand code plus a
# ResNet-PointNet on the object's surface points in its own normalised frame -> 128-d.
inherit_from: gf-recon-paper.yaml
model:
  image_dim: 128
  known_object: {code_dim: 128, hidden_dim: 128, num_blocks: 5}
