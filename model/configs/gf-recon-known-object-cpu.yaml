# Known object (FHB setting), CPU size: 128-d image code + 128-d ResNet-PointNet object code
# from 1024 object surface points in the object's own normalised frame.
inherit_from: gf-recon-cpu.yaml
model:
  image_dim: 128
  known_object: {code_dim: 128, hidden_dim: 64, num_blocks: 5}
