# GF-2De+L, CPU size: two decoders, interpenetration and contact losses from half-way.
inherit_from: gf-recon-2de-cpu.yaml
losses:
  penetration: {weight: 1.0, start: 0.5}
  contact: {weight: 0.1, start: 0.5, alpha: 0.005}
