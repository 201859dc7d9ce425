#!/usr/bin/env bash
# The exact commands that produced the bundled checkpoints (model/checkpoints/).
# Each step writes to disk and resumes after a kill (re-run the same line).
set -euo pipefail
DATA=${DATA:-/work/data/small}
RUNS=${RUNS:-runs}
# 1. dataset (2 workers, ~21-32 min on 2 cores)
graspfield data build --preset small --out "$DATA" --workers 2
# 2. hand-frame grasping field gf-grasp-v1 v1.2 (docs/MODEL_CARD.md): the full 3,000-step
#    schedule of gf-grasp-cpu-frame2 (grad clip 1, no weight decay on weight-norm directions),
#    ~55 min on 1 thread; then the ex-post sampling prior (temperature 0.7), ~1 min.
graspfield train --config gf-grasp-cpu-frame2 --data "$DATA" --out "$RUNS/gf-grasp-v3f" --bf16 --threads 1
graspfield fit-prior --checkpoint "$RUNS/gf-grasp-v3f/last.safetensors" --data "$DATA" \
  --out "$RUNS/gf-grasp-v3f/final.safetensors" --passes 2 --temperature 0.7 --threads 2
# 2b. gf-grasp-v1 v1.3 (replaced): the skeleton-aware part head (gf-grasp-cpu-frame4: joint head
#     + bone distances), warm-started from step 2's file, 4,000 steps (~56 min on 2 threads);
#     then the sampling prior refitted (~40 s).
graspfield train --config gf-grasp-cpu-frame4 --data "$DATA" --out "$RUNS/gf-grasp-v7" --bf16 --threads 2 \
  --set train.init_from="$RUNS/gf-grasp-v3f/final.safetensors"
graspfield fit-prior --checkpoint "$RUNS/gf-grasp-v7/last.safetensors" --data "$DATA" \
  --out "$RUNS/gf-grasp-v7/final.safetensors" --passes 2 --temperature 0.7 --threads 2
# 2c. gf-grasp-v1 v1.4 (replaced by v1.5): the same weights plus a grasp bank (the 1,051 training grasps'
#     posterior means, wrist frames, hands, and their objects' shape descriptors and principal
#     axes; 16 neighbours), which sampling then draws from; the Gaussians are kept (~30 s).
#     The v1.4 file was made from the bundled v1.3 file (same weights as step 2b's output).
graspfield fit-prior --checkpoint "$RUNS/gf-grasp-v7/final.safetensors" --data "$DATA" \
  --out "$RUNS/gf-grasp-v7/bank.safetensors" --no-gaussian --bank --bank-neighbours 16 --threads 1
# 2d. gf-grasp-v1 v1.5 (bundled in session 10, replaced by v1.6): v1.3's recipe retrained with a leaky object
#     encoder (gf-grasp-cpu-frame5; v1.3's ReLU encoder had died: one code for every cloud),
#     warm-started from step 2's file, 4,000 steps (75 min on 1 thread next to evaluations);
#     then the sampling prior and the grasp bank (with the hands' poses, for the optional
#     physics pre-screen) refitted (~1 min).
graspfield train --config gf-grasp-cpu-frame5 --data "$DATA" --out "$RUNS/gf-grasp-v8" --bf16 --threads 1 \
  --set train.init_from="$RUNS/gf-grasp-v3f/final.safetensors"
graspfield fit-prior --checkpoint "$RUNS/gf-grasp-v8/last.safetensors" --data "$DATA" \
  --out "$RUNS/gf-grasp-v8/final.safetensors" --passes 2 --temperature 0.7 --threads 1
graspfield fit-prior --checkpoint "$RUNS/gf-grasp-v8/final.safetensors" --data "$DATA" \
  --out "$RUNS/gf-grasp-v8/bank.safetensors" --no-gaussian --bank --bank-neighbours 16 --threads 1
# 2e. gf-grasp-v1 v1.6 (session 12): the default dataset (its build: docs/DATASET.md), preset
#     gf-grasp-cpu-frame6 (frame5 with a 10x joint weight), warm-started from step 2d's file
#     (v1.5), 3,200 steps (40.4 min on 2 threads, bundled); then the sampling prior (one pass over
#     the 9,179 training grasps) and a grasp bank of 6,000 of them, evenly spaced (a bank of
#     all 9,179 would put the file over 25 MB).
DEFAULT=${DEFAULT:-/work/data/default}
# The sampling prior (one pass over the default training grasps) and a bank of 6,000 of them
# (evenly spaced; all 9,179 would put the file over 25 MB): RUN/last -> RUN/final -> RUN/bank.
default_prior_and_bank() {
  graspfield fit-prior --checkpoint "$1/last.safetensors" --data "$DEFAULT" \
    --out "$1/final.safetensors" --passes 1 --temperature 0.7 --threads 2
  graspfield fit-prior --checkpoint "$1/final.safetensors" --data "$DEFAULT" \
    --out "$1/bank.safetensors" --no-gaussian --bank --bank-neighbours 16 \
    --bank-max-grasps 6000 --threads 2
}
graspfield data build --preset default --out "$DEFAULT" --workers 2
graspfield train --config gf-grasp-cpu-frame6 --data "$DEFAULT" --out "$RUNS/gf-grasp-v10" --bf16 --threads 2 \
  --steps 3200 --set train.init_from="$RUNS/gf-grasp-v8/bank.safetensors"
default_prior_and_bank "$RUNS/gf-grasp-v10"
# 2f. gf-grasp-v1 v1.7 (session 13, bundled): preset gf-grasp-cpu-frame7 (frame6 + a hand encoder
#     that also reads the true skeleton), warm-started from step 2e's file (v1.6), 3,200 steps;
#     that run's ReLU skeleton MLP died (docs/MODEL_CARD.md), so its weights were restarted with
#     a fresh leaky MLP (last layer zero: the same field) and trained 1,600 more steps (22 min on
#     2 threads), then the sampling prior and the bank as in 2e.
graspfield train --config gf-grasp-cpu-frame7 --data "$DEFAULT" --out "$RUNS/gf-grasp-v11" --bf16 --threads 2 \
  --steps 3200 --set train.init_from="$RUNS/gf-grasp-v10/bank.safetensors"
python scripts/reset_skeleton.py "$RUNS/gf-grasp-v11/last.safetensors" "$RUNS/gf-grasp-v11/reskel.safetensors"
graspfield train --config gf-grasp-cpu-frame7 --data "$DEFAULT" --out "$RUNS/gf-grasp-v12" --bf16 --threads 2 \
  --steps 1600 --set train.init_from="$RUNS/gf-grasp-v11/reskel.safetensors"
default_prior_and_bank "$RUNS/gf-grasp-v12"
# 3. the paper's baseline (parameter regression) on the default dataset (session 14), 5.5 min on
#    2 threads. (Sessions 2-13 bundled runs/baseline-v1: the same command on "$DATA", the small set.)
graspfield train --config baseline-cpu --data "$DEFAULT" --out "$RUNS/baseline-v2" --bf16 --threads 2 \
  --steps 600 --set losses.kl.weight=1e-4
cp "$RUNS/gf-grasp-v12/bank.safetensors" model/checkpoints/gf-grasp-v1.safetensors
mkdir -p model/checkpoints/baselines
cp "$RUNS/baseline-v2/best.safetensors" model/checkpoints/baselines/baseline-v1.safetensors
# 4. single-image reconstruction gf-recon-v1 v1.0 (issue 7; docs/MODEL_CARD.md, gf-recon): 16 extra
#    random views per training grasp (~6 min), then GF+L in two stages on one torch thread:
#    stage 1 the views preset with a joint head (4,000 of an 11,000-step schedule, ~14 min),
#    stage 2 warm-started from it with a quarter of the queries inside the object (7,500
#    steps, ~27 min).
graspfield data add-views "$DATA" --views 16 --workers 1
graspfield train --config gf-recon-cpu-views --data "$DATA" --out "$RUNS/gf-recon-v6" --bf16 --threads 1 \
  --steps 11000 --stop-at 4000
graspfield train --config gf-recon-cpu-views-inside --data "$DATA" --out "$RUNS/gf-recon-v7" --bf16 \
  --threads 1 --steps 7500 --set train.init_from="$RUNS/gf-recon-v6/last.safetensors"
# 4b. gf-recon-v1 v1.1 (bundled in session 15, replaces step 4's file): stage 3, warm-started from
#     stage 2 on the default set (9,179 training grasps, one render each), 18,000 steps on one
#     torch thread (~80 min at 60 grasps/s, evaluations on the other core).
graspfield train --config gf-recon-cpu-views-inside --data "$DEFAULT" --out "$RUNS/gf-recon-v8" --bf16 \
  --threads 1 --steps 18000 --set train.init_from="$RUNS/gf-recon-v7/last.safetensors"
cp "$RUNS/gf-recon-v8/last.safetensors" model/checkpoints/gf-recon-v1.safetensors
# 4c. gf-recon-v1 v1.2 (bundled in session 16, replaces step 4b's file): stage 4, stage 3 continued
#     at half the lr with every loss on from step 0, stopped at step 6,750 of its 20,000-step
#     schedule (~26 min; the val joint head had stopped falling at 64 px), then stage 5 on
#     128-px crops of the 256-px renders (11,000 steps, ~60 min at 50 grasps/s), then stage 6,
#     the same at lr 5e-4 (5,000 steps, ~27 min); one thread each.
ON0=(--set losses.penetration.start=0 --set losses.contact.start=0 --set losses.part.start=0)
graspfield train --config gf-recon-cpu-views-inside --data "$DEFAULT" --out "$RUNS/gf-recon-v9" --bf16 \
  --threads 1 --steps 20000 --stop-at 6750 --set train.init_from="$RUNS/gf-recon-v8/last.safetensors" \
  --set train.lr=1e-3 "${ON0[@]}"
graspfield train --config gf-recon-cpu-views-inside --data "$DEFAULT" --out "$RUNS/gf-recon-v10b" --bf16 \
  --threads 1 --steps 11000 --set train.init_from="$RUNS/gf-recon-v9/last.safetensors" \
  --set train.lr=1e-3 --set data.image_size=128 "${ON0[@]}"
graspfield train --config gf-recon-cpu-views-inside --data "$DEFAULT" --out "$RUNS/gf-recon-v11" --bf16 \
  --threads 1 --steps 5000 --set train.init_from="$RUNS/gf-recon-v10b/last.safetensors" \
  --set train.lr=5e-4 --set data.image_size=128 "${ON0[@]}"
cp "$RUNS/gf-recon-v11/last.safetensors" model/checkpoints/gf-recon-v1.safetensors
# 4d. gf-recon-v1 v1.3 (bundled in session 20, replaces step 4c's file): stage 7, stage 6
#     continued on every third training shard (data.train_shard_stride=3: 50 of the 150
#     shards, five of each category's fifteen, 3,029 grasps on session 20's build), each with
#     16 extra random views (17 images per grasp; add-views renders only those shards,
#     ~25 s each), 128-px crops, lr 5e-4, 10,000 steps on one torch thread with one loader
#     process (~70 min at 37 grasps/s on session 20's AVX-512 machine).
graspfield data add-views "$DEFAULT" --views 16 --workers 1 --shard-stride 3
graspfield train --config gf-recon-cpu-views-inside --data "$DEFAULT" --out "$RUNS/gf-recon-v12" --bf16 \
  --threads 1 --steps 10000 --set train.init_from="$RUNS/gf-recon-v11/last.safetensors" \
  --set train.lr=5e-4 --set data.image_size=128 --set data.train_shard_stride=3 \
  --set data.val_grasps=256 --set train.num_workers=1 "${ON0[@]}"
cp "$RUNS/gf-recon-v12/last.safetensors" model/checkpoints/gf-recon-v1.safetensors

# 4e. gf-recon-v1 v1.4 (bundled in session 21, replaces step 4d's file): stage 8, stage 7
#     continued with an eighth of every item's queries outside the stored scene box
#     (gf-recon-cpu-views-far: data.far_fraction=0.125, targets a lower bound of both SDFs),
#     on the same shards and views as 4d, lr 5e-4, 10,000 steps (86 min at ~31 grasps/s on
#     session 21's AVX-512 machine, next to a niced dataset build).
graspfield train --config gf-recon-cpu-views-far --data "$DEFAULT" --out "$RUNS/gf-recon-v13" --bf16 \
  --threads 1 --steps 10000 --set train.init_from="$RUNS/gf-recon-v12/last.safetensors" \
  --set train.lr=5e-4 --set data.image_size=128 --set data.train_shard_stride=3 \
  --set data.val_grasps=256 --set train.num_workers=1 "${ON0[@]}"
cp "$RUNS/gf-recon-v13/last.safetensors" model/checkpoints/gf-recon-v1.safetensors
