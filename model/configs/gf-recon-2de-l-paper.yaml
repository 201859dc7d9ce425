# GF-2De+L, paper sizes: one decoder per SDF, interpenetration and contact losses switched on
# at half of training (the other-mesh mask goes off when the contact loss starts, as in the
# paper's appendix). The paper gives no weights or start; these are ours.
inherit_from: gf-recon-paper.yaml
model:
  decoder: {branches: 2}
losses:
  penetration: {weight: 1.0, start: 0.5}
  contact: {weight: 0.1, start: 0.5, alpha: 0.005}
