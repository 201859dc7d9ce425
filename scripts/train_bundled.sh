#!/usr/bin/env bash
# The exact commands that produced the bundled checkpoints (model/checkpoints/).
# Each step writes to disk and resumes after a kill (re-run the same line).
set -euo pipefail
DATA=${DATA:-/work/data/small}
RUNS=${RUNS:-runs}
# 1. dataset (2 workers, ~32 min on 2 cores)
graspfield data build --preset small --out "$DATA" --workers 2
# 2. grasping-field VAE gf-grasp-v1 (11 min). The overrides pin the preset as it was for v1
#    (plain xyz input x 8, lr 5e-4; the preset has since moved to Fourier features). Part head
#    over the second half with a weight that does not swamp the SDF loss; KL weight 0.1 per grasp
#    divided by the 2048 query points the SDF loss is averaged over (the paper sums over points;
#    0.1 on a per-point mean collapses the posterior).
graspfield train --config gf-grasp-cpu --data "$DATA" --out "$RUNS/gf-grasp-v1" --bf16 --threads 2 \
  --steps 1200 --set losses.part.start=0.5 --set losses.part.weight=0.02 --set losses.kl.weight=5e-5 \
  --set model.decoder.fourier_bands=0 --set model.decoder.xyz_scale=8.0 --set train.lr=5e-4
# 3. the paper's baseline (parameter regression), 9 min
graspfield train --config baseline-cpu --data "$DATA" --out "$RUNS/baseline-v1" --bf16 --threads 1 \
  --steps 600 --set losses.kl.weight=1e-4
cp "$RUNS/gf-grasp-v1/best.safetensors" model/checkpoints/gf-grasp-v1.safetensors
mkdir -p model/checkpoints/baselines
cp "$RUNS/baseline-v1/best.safetensors" model/checkpoints/baselines/baseline-v1.safetensors
# 4. single-image reconstruction gf-recon-v1 (GF+L: one decoder, interpenetration + contact
#    losses from half-way; issue 7), ~25 min on 2 cores
graspfield train --config gf-recon-cpu-l --data "$DATA" --out "$RUNS/gf-recon-v1" --bf16 --threads 2 \
  --steps 3000
cp "$RUNS/gf-recon-v1/last.safetensors" model/checkpoints/gf-recon-v1.safetensors  # not best: val_loss is masked before the switch, unmasked after
