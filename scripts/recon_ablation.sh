#!/usr/bin/env bash
# Issue 7's one- vs two-decoder and +/- L comparison (docs/MODEL_CARD.md, gf-recon, "Session 16"):
# the four variants trained the same way with the bundled gf-recon-v1 recipe
# (gf-recon-cpu-views-inside: 64-px crops, linear joint head, a quarter of the queries inside the
# object), differing only in the decoder's branches and in whether the interpenetration and
# contact losses (+L) switch on half-way; then one Table-2 evaluation of all four on the same test
# images. Every variant starts from the same trained image encoder and joint head (ENCODER, the
# bundled v1.1's stage-3 run by default) under a fresh decoder: from scratch, 2,500 CPU steps do
# not get the encoder reading the image (val joint head 8.7-10 cm, the mean hand; measured), and
# the comparison would be between four mean blobs. Each step writes to disk; re-run a line after a
# kill with --resume. Measured (session 16): 13-14 min per variant on 1 thread, 23 min for the
# evaluation of 20 images, with the object then meshed at -0.75 mm (now -0.5 mm by default).
set -euo pipefail
DATA=${DATA:-/work/data/default}
RUNS=${RUNS:-runs}
STEPS=${STEPS:-2500}
GRASPS=${GRASPS:-20}
ENCODER=${ENCODER:-$RUNS/gf-recon-v8/last.safetensors}
NOL=(--set losses.penetration.weight=0 --set losses.contact.weight=0)
COMMON=(--config gf-recon-cpu-views-inside --data "$DATA" --bf16 --threads 1 --steps "$STEPS"
        --set train.val_every=500 --set train.init_from="$ENCODER"
        --set 'train.init_modules=[image_encoder,joint_head]')
graspfield train "${COMMON[@]}" --out "$RUNS/abl16-gf" "${NOL[@]}"
graspfield train "${COMMON[@]}" --out "$RUNS/abl16-gf-l"
graspfield train "${COMMON[@]}" --out "$RUNS/abl16-2de" "${NOL[@]}" --set model.decoder.branches=2
graspfield train "${COMMON[@]}" --out "$RUNS/abl16-2de-l" --set model.decoder.branches=2
graspfield eval --task reconstruct --split test --data "$DATA" --resolution 64 --threads 1 \
  --max-grasps "$GRASPS" --out "$RUNS/eval16/abl" \
  --checkpoint "$RUNS/abl16-gf/last.safetensors" --checkpoint "$RUNS/abl16-2de/last.safetensors" \
  --checkpoint "$RUNS/abl16-gf-l/last.safetensors" --checkpoint "$RUNS/abl16-2de-l/last.safetensors"
