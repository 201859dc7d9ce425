# Stage 8 of the bundled gf-recon-v1 (scripts/train_bundled.sh step 4e): gf-recon-cpu-views-inside
# with an eighth of every item's queries drawn outside the scene box that the stored queries
# cover (data.far_fraction), up to the Reconstructor's object box (0.26 m from the hand root).
# Measured in session 21 on 10 test images of v1.3: 14 % of the predicted object surface lay
# outside that box, where no query had ever supervised the field, and the object Chamfer
# without those parts was 21.5 cm² against 35.9 cm² with them (docs/MODEL_CARD.md).
inherit_from: gf-recon-cpu-views-inside.yaml
data:
  far_fraction: 0.125
