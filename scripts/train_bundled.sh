#!/usr/bin/env bash
# The exact commands that produced the bundled checkpoints (model/checkpoints/).
# Each step writes to disk and resumes after a kill (re-run the same line).
set -euo pipefail
DATA=${DATA:-/work/data/small}
RUNS=${RUNS:-runs}
# 1. dataset (2 workers, ~45 min on 2 cores)
graspfield data build --preset small --out "$DATA" --workers 2
# 2. grasping-field VAE (CPU preset, bf16 autocast, run length fitted to the time available;
#    the part head is trained over the second half with a weight that does not swamp the SDF loss;
#    KL weight 0.1 per grasp divided by the 2048 query points the SDF loss is averaged over, as the
#    paper sums the reconstruction loss over points — with 0.1 on a per-point mean the posterior collapses)
graspfield train --config gf-grasp-cpu --data "$DATA" --out "$RUNS/gf-grasp-v1" --bf16 --threads 2 \
  --steps "${GF_STEPS:-1500}" --set losses.part.start=0.5 --set losses.part.weight=0.02 --set losses.kl.weight=5e-5
# 3. the paper's baseline (parameter regression)
graspfield train --config baseline-cpu --data "$DATA" --out "$RUNS/baseline-v1" --bf16 --threads 2 \
  --steps "${BASELINE_STEPS:-1500}"
cp "$RUNS/gf-grasp-v1/best.safetensors" model/checkpoints/gf-grasp-v1.safetensors
mkdir -p model/checkpoints/baselines
cp "$RUNS/baseline-v1/best.safetensors" model/checkpoints/baselines/baseline-v1.safetensors
