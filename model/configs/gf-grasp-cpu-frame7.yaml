# gf-grasp-cpu-frame6 with a hand encoder that also reads the true hand skeleton (the 21
# keypoints in the hand frame, an MLP added to the point-cloud encoder's output, as
# GrabNet's encoder reads the MANO parameters next to the object), session 13.
# Measured on the default test split with the bundled v1.6 (frame6): the joint head's
# keypoints are 6.2 mm off and the part head, handed the true keypoints instead, labels
# 90.3 % of the points within 1 cm of the hand right (87.1 % with its own): the finger pose
# the point-cloud posterior carries bounds the part accuracy. The skeleton MLP's last layer
# starts at zero, so a warm start from a frame6 file computes the same field at step 0.
# Sampling (prior draws, the grasp bank's posterior means) is unchanged; every posterior
# (training, fit-prior, eval-field) then needs the keypoints, which the dataset stores.
# Warm-started from the bundled v1.6 file: --set train.init_from=... (scripts/train_bundled.sh).
inherit_from: gf-grasp-cpu-frame6.yaml
model:
  encoder:
    skeleton: true
