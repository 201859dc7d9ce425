"""End-to-end time of one grasp (encode, decode + mesh, fit, refine), median over objects.

With ``--hold`` the Generator's physics hold test runs too (its stage ``hold`` and the
draws it took are printed; a redrawn grasp pays decode, fit and refine again); ``--set
FIELD=VALUE`` overrides Generator settings as ``graspfield eval --set`` does (e.g.
``hold_prescreen=8``: the physics pre-screen of the draws, whose simulations also count as
``hold``). ``--against FIELD=VALUE`` (repeatable) adds a second Generator with those
settings on top of ``--set``'s and runs both on each object in turn, alternating which goes
first, so a noisy machine slows both alike: it prints the second's stage medians too and
the ratio of the two totals' medians, with the paired per-object difference.

    python scripts/bench_grasp_time.py --checkpoint model/checkpoints/gf-grasp-v1.safetensors \\
        --data /work/data/small --objects 8 --threads 2

Objects: the first distinct objects of the test split (3,000-point clouds from the
dataset; the first categories only, whose objects are mostly convex), or with ``--spread``
that many objects evenly spaced over the split's categories (as ``graspfield eval
--max-objects`` picks them), their clouds sampled from the meshes as the evaluation does.
Metrics are switched off (they are not part of producing a grasp). Prints the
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
    parser.add_argument("--spread", action="store_true",
                        help="objects evenly spaced over the split's categories (as eval picks "
                             "them) instead of the first distinct ones")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="GeneratorConfig override, as graspfield eval --set (repeatable; "
                             "e.g. hold_prescreen=8)")
    parser.add_argument("--against", action="append", default=[], metavar="FIELD=VALUE",
                        help="a reference Generator with these settings too, interleaved "
                             "per object (repeatable)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    from model.pipeline.generator import Generator, GeneratorConfig
    from training.commands.evaluate import _generator_config

    config = _generator_config(GeneratorConfig(metrics=False, hold_test=args.hold), args.set)
    if args.resolution is not None:
        config.resolution = args.resolution
    gens = {"run": Generator.from_checkpoint(args.checkpoint, config=config)}
    if args.against:
        gens["against"] = Generator.from_checkpoint(
            args.checkpoint, config=_generator_config(config, args.against))
    clouds = (_spread_clouds(args.data, args.objects, args.seed) if args.spread
              else _first_clouds(args.data, args.objects))
    for gen in gens.values():
        gen.generate(clouds[0], num_grasps=1, seed=args.seed)  # warm-up
    totals: dict[str, list[float]] = {name: [] for name in gens}
    stages: dict[str, dict[str, list[float]]] = {name: {} for name in gens}
    failed, draws = dict.fromkeys(gens, 0), dict.fromkeys(gens, 0)
    for k, cloud in enumerate(clouds):
        order = list(gens) if k % 2 == 0 else list(reversed(gens))
        for name in order:
            t = time.perf_counter()
            res = gens[name].generate(cloud, num_grasps=1, seed=args.seed + k)
            totals[name].append(time.perf_counter() - t)
            failed[name] += int(res.failed)
            draws[name] += int(res.timings.get("attempts", 1))
            for stage in ("encode", "decode_mesh", "fit", "refine", "hold"):
                stages[name].setdefault(stage, []).append(float(res.timings.get(stage, 0.0)))
    for name in gens:
        settings = args.set + (args.against if name == "against" else [])
        print(f"{'reference' if name == 'against' else 'run'}: {len(clouds)} objects, 1 grasp "
              f"each, {args.threads} threads, failed {failed[name]}, hold test "
              f"{'on' if args.hold else 'off'}, draws {draws[name]}"
              + (f", settings {' '.join(settings)}" if settings else ""))
        for stage, values in stages[name].items():
            if any(values):
                print(f"  {stage:12s} median {statistics.median(values):.3f} s")
        print(f"  total        median {statistics.median(totals[name]):.3f} s, "
              f"p90 {float(np.percentile(totals[name], 90)):.3f} s")
    if "against" in gens:
        diff = np.asarray(totals["run"]) - np.asarray(totals["against"])
        ratio = statistics.median(totals["run"]) / statistics.median(totals["against"])
        print(f"run / reference: {ratio:.3f}x median total; paired difference "
              f"{diff.mean():+.3f} +- {diff.std(ddof=1) / np.sqrt(len(diff)):.3f} s (mean +- s.e.)")

def _first_clouds(data: Path, n: int) -> list[np.ndarray]:
    """The dataset's 3,000-point clouds (metres) of the split's first ``n`` distinct objects."""
    from model.geometry.frames import GF_SCALE
    from training.dataset import GraspShardDataset

    ds = GraspShardDataset(data, "test", queries_per_grasp=0, object_points=3000,
                           hand_points=16)
    clouds, seen = [], set()
    for i in range(len(ds)):
        pts = ds[i]["object_points"].numpy() / GF_SCALE
        key = tuple(np.round(np.ptp(pts, axis=0), 3))
        if key not in seen:
            seen.add(key)
            clouds.append(pts)
        if len(clouds) >= n:
            break
    return clouds


def _spread_clouds(data: Path, n: int, seed: int) -> list[np.ndarray]:
    """Clouds (metres, ``CLOUD_POINTS`` each) of ``n`` test objects evenly spaced over the
    split, sampled from their meshes as ``graspfield eval`` samples them."""
    from model.geometry.sampling import sample_surface
    from model.pipeline.evaluation import CLOUD_POINTS, dataset_objects

    return [sample_surface(obj.vertices, obj.faces, CLOUD_POINTS, seed + k)[0]
            for k, obj in enumerate(dataset_objects(data, "test", n, gt_per_object=0))]


if __name__ == "__main__":
    main()
