# gf-grasp-cpu-frame4 with a leaky object encoder (session 10). The frame4 run that made
# gf-grasp-v1 v1.3 killed its object encoder: every pooled feature before the final ReLU
# went <= 0, so the code was fc_c's bias for every cloud and no gradient reached the
# encoder again (val_object_code_std 0). A LeakyReLU (slope 0.1) there keeps a gradient.
# Warm-started from v1.2 (live encoder): --set train.init_from=... (scripts/train_bundled.sh).
inherit_from: gf-grasp-cpu-frame4.yaml
model:
  encoder: {final_activation: leaky_relu}
