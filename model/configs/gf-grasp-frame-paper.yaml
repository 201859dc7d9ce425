# The paper's sizes and schedule (gf-grasp-paper) with the explicit hand frame of the CPU
# preset gf-grasp-cpu-frame: the hand branch reads queries in the wrist frame carried in
# the latent, and a conditional frame prior draws that frame at inference. The KL weight
# follows the per-point-mean reconstruction loss (0.1 / 2,000 would match the paper's sum
# over 20,000 points at the paper's 0.1; 5e-5 as on CPU keeps the same per-point ratio).
inherit_from: gf-grasp-paper.yaml
model:
  encoder: {log_std_offset: -3.0}
  decoder: {hand_frame: true}
  frame_prior: {latent_dim: 16, hidden: 256}
losses:
  kl: {weight: 5.0e-5}
  frame: {weight: 0.1, kl: 1.0e-4}
