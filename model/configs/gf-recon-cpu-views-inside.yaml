# Stage 2 of the bundled gf-recon-v1 (scripts/train_bundled.sh step 4): gf-recon-cpu-views,
# warm-started from stage 1 (train.init_from), with a quarter of every item's queries drawn
# inside the object (data.object_inside_fraction; ~37 % inside instead of ~16 %). Measured in
# session 4: after 4,000 stage-1 steps the object SDF predicted at the val queries was
# 3-5 mm at its lowest, never negative: under the L1 loss the field predicts the median
# and, unsure where the object is, "outside" everywhere. More inside points lower the
# inside probability the field needs before it predicts inside (docs/MODEL_CARD.md).
inherit_from: gf-recon-cpu-views.yaml
data:
  object_inside_fraction: 0.25
