# gf-grasp-cpu-frame2 on the default dataset (session 5): the bundled gf-grasp-v1 v1.2
# (frame2 on the small set) missed the part accuracy target (83.8 % at test against >= 90 %)
# with its val part accuracy flat at ~86.7 % over the last 1,000 steps, so the part head
# gets the official GF code's weight 0.1 (was 0.05). Everything else as frame2: the same
# 3,000-step schedule, which on ~8.5k training grasps is ~5.5 epochs instead of ~40.
inherit_from: gf-grasp-cpu-frame2.yaml
losses:
  part: {weight: 0.1, start: 0.1}
