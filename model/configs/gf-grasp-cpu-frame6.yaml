# gf-grasp-cpu-frame5 with a 10x joint-head weight, for the default dataset (session 12).
# Measured on the default test split with the bundled v1.5 (frame5): the skeleton-aware part
# head reaches 86.7 % with its own joints (7.5 mm keypoint error) and 89.6 % when handed the
# true joints; labelling by the nearest vertex of the true hand agrees with 97.0 % of the
# labels, but only 88.2 % once the hand pose is off by 5.6 mm (0.1 rad pose noise)
# (/work/data/diag/*.py, docs/MODEL_CARD.md "Session 12"). The part accuracy target (90 %)
# needs keypoints good to ~4 mm, so the joint loss weighs 10 instead of 3.
# Warm-started from the bundled v1.5 file: --set train.init_from=... (scripts/train_bundled.sh).
inherit_from: gf-grasp-cpu-frame5.yaml
losses:
  joints: {weight: 10.0}
