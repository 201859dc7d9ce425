# GF+L, CPU size: gf-recon-cpu with the interpenetration and contact losses from half-way
# (the other-mesh mask switches off when the contact loss starts). The bundled gf-recon-v1.
inherit_from: gf-recon-cpu.yaml
losses:
  penetration: {weight: 1.0, start: 0.5}
  contact: {weight: 0.1, start: 0.5, alpha: 0.005}
