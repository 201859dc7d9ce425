# GF-2De, CPU size: one decoder per SDF (the hand branch carries the part head).
inherit_from: gf-recon-cpu.yaml
model:
  decoder: {branches: 2}
