# gf-grasp-cpu-frame, second CPU run (session 3). Changes, each for a measured problem of the
# first run (runs/gf-grasp-v2f, docs/MODEL_CARD.md):
# - grad_clip 1.0: the first run went NaN at step ~1,770;
# - part head weight 0.05 from 10 % (was 0.02 from 25 %): part accuracy 82 % at val;
# - KL weight 1e-5 (was 5e-5): the hand latent had collapsed to ~3 nats, i.e. it carried
#   almost nothing about the finger pose; the ex-post prior (graspfield fit-prior) keeps
#   prior draws on the aggregate posterior;
# - 3,000 steps with the learning rate cut to 0.2x at 60 %: train and val hand L1 were level
#   (2.0 / 2.06 mm), i.e. under-fitted, not over-fitted.
inherit_from: gf-grasp-cpu-frame.yaml
losses:
  kl: {weight: 1.0e-5}
  part: {weight: 0.05, start: 0.1}
train:
  grad_clip: 1.0
  steps: 3000
  lr_decay_at: 0.6
  lr_decay_factor: 0.2
  val_every: 500
