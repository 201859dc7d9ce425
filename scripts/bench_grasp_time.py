"""End-to-end time of one grasp (encode, decode + mesh, fit, refine), median over objects.

With ``--hold`` the Generator's physics hold test runs too (its stage ``hold`` and the
draws it took are printed; a redrawn grasp pays decode, fit and refine again); ``--set
FIELD=VALUE`` overrides Generator settings as ``graspfield eval --set`` does (e.g.
``hold_prescreen=8``: the physics pre-screen of the draws, whose simulations also count as
``hold``).

    python scripts/bench_grasp_time.py --checkpoint model/checkpoints/gf-grasp-v1.safetensors \\
        --data /work/data/small --objects 8 --threads 2

Objects: the first distinct objects of the test split (3,000-point clouds from the
dataset). Metrics are switched off (they are not part of producing a grasp). Prints the
per-stage medians and the total's median and p90; one warm-up grasp is not counted.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
import torch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--objects", type=int, default=8)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--resolution", type=int, default=None,
                        help="meshing grid points per axis (default: the Generator's)")
    parser.add_argument("--hold", action="store_true", help="run the hold test")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="GeneratorConfig override, as graspfield eval --set (repeatable; "
                             "e.g. hold_prescreen=8)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    from model.geometry.frames import GF_SCALE
    from model.pipeline.generator import Generator, GeneratorConfig
    from training.commands.evaluate import _generator_config
    from training.dataset import GraspShardDataset

    config = _generator_config(GeneratorConfig(metrics=False, hold_test=args.hold), args.set)
    if args.resolution is not None:
        config.resolution = args.resolution
    gen = Generator.from_checkpoint(args.checkpoint, config=config)
    ds = GraspShardDataset(args.data, "test", queries_per_grasp=0, object_points=3000,
                           hand_points=16)
    clouds, seen = [], set()
    for i in range(len(ds)):
        pts = ds[i]["object_points"].numpy() / GF_SCALE
        key = tuple(np.round(np.ptp(pts, axis=0), 3))
        if key not in seen:
            seen.add(key)
            clouds.append(pts)
        if len(clouds) >= args.objects:
            break
    gen.generate(clouds[0], num_grasps=1, seed=args.seed)  # warm-up
    totals, stages, failed, draws = [], {}, 0, 0
    for k, cloud in enumerate(clouds):
        t = time.perf_counter()
        res = gen.generate(cloud, num_grasps=1, seed=args.seed + k)
        totals.append(time.perf_counter() - t)
        failed += int(res.failed)
        draws += int(res.timings.get("attempts", 1))
        for name in ("encode", "decode_mesh", "fit", "refine", "hold"):
            stages.setdefault(name, []).append(float(res.timings.get(name, 0.0)))
    if not any(stages["hold"]):
        del stages["hold"]
    print(f"{len(clouds)} objects, 1 grasp each, {args.threads} threads, failed {failed}, "
          f"hold test {'on' if args.hold else 'off'}, draws {draws}"
          + (f", settings {' '.join(args.set)}" if args.set else ""))
    for name, values in stages.items():
        print(f"  {name:12s} median {statistics.median(values):.3f} s")
    print(f"  total        median {statistics.median(totals):.3f} s, "
          f"p90 {float(np.percentile(totals, 90)):.3f} s")


if __name__ == "__main__":
    main()
