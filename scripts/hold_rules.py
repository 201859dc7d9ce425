"""Which hold-test score predicts the true-mesh simulation best (offline, same draws).

    python scripts/hold_rules.py --data /work/data/small --split val --objects 20

For each object, 5 grasps x 3 draws (the bank picks of ``Generator._bank_pick`` for
attempts 0, 1, 2) are decoded, fitted and refined once; each refined hand is simulated
against the cloud's reconstructed surface (V-HACD 20k, as the Generator) as placed and
shifted 1.5 mm along +-x, +-y, +-z, and against the true mesh. Then every rule (which
copies to average, threshold, draw order) is replayed on those numbers: the true
displacement of the grasps it would keep and the draws it would spend. Writes the raw
numbers to ``--out`` (JSON).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch

OFFSETS = [np.zeros(3)] + [s * 0.0015 * e for e in np.eye(3) for s in (1, -1)]
RULES = {"hand only": [0], "hand + x": [0, 1, 2], "hand + y": [0, 3, 4], "hand + z": [0, 5, 6],
         "hand + x, y": [0, 1, 2, 3, 4], "hand + x, y, z": list(range(7))}


def simulate(args: argparse.Namespace) -> list[dict]:
    from model.geometry.frames import GF_SCALE
    from model.geometry.sampling import sample_surface
    from model.metrics.simulation import ObjectSimulation, VhacdParams
    from model.pipeline.evaluation import CLOUD_POINTS, dataset_objects
    from model.pipeline.field import meshing_bounds
    from model.pipeline.generator import Generator

    gen = Generator.from_checkpoint(args.checkpoint)
    faces = np.asarray(gen.hand.faces)
    rows = []
    for i, obj in enumerate(dataset_objects(args.data, args.split, args.objects)):
        seed = 1000 * i
        cloud = sample_surface(obj.vertices, obj.faces, CLOUD_POINTS, seed)[0]
        centre, centred, code, latent = gen.encode_object(cloud, seed)
        sdf = gen.object_sdf(centred, latent)
        bank = gen._bank_candidates(code, centred, sdf)
        lat = torch.cat([gen._bank_pick(bank, seed + k, a) for a in range(3) for k in range(5)])
        cands = gen._decode_fit_refine(lat, [seed + k for _ in range(3) for k in range(5)],
                                       meshing_bounds(centred * GF_SCALE), True, lambda s=sdf: s, {})
        mv, mf = sdf.surface_mesh()
        with tempfile.TemporaryDirectory() as tmp:
            cloud_world = ObjectSimulation(mv.astype(np.float64), mf, cache_dir=tmp,
                                           vhacd_params=VhacdParams(resolution=20_000))
            true_world = ObjectSimulation(obj.vertices - centre, obj.faces)
            for j, cand in enumerate(cands):
                if cand is None:
                    continue
                hv = cand.vertices.numpy().astype(np.float64)
                rows.append({"object": obj.object_id, "grasp": j % 5, "draw": j // 5,
                             "cloud": [cloud_world.displacement(hv + o, faces).displacement_cm
                                       for o in OFFSETS],
                             "true": true_world.displacement(hv, faces).displacement_cm})
            cloud_world.close()
            true_world.close()
        print(f"{obj.object_id}: {sum(c is not None for c in cands)} draws", flush=True)
    return rows


def replay(rows: list[dict]) -> None:
    by: dict[tuple, dict[int, dict]] = defaultdict(dict)
    for r in rows:
        by[(r["object"], r["grasp"])][r["draw"]] = r
    print("| score | threshold cm | draw order | true displacement cm | draws per grasp |")
    print("|---|---|---|---|---|")
    for name, copies in RULES.items():
        for threshold in (1.5, 2.0):
            for order in ((0, 1, 2), (0, 2, 1)):
                kept, draws = [], 0
                for d in by.values():
                    best = None
                    for a in order:
                        if a not in d:
                            continue
                        draws += 1
                        score = float(np.mean([d[a]["cloud"][c] for c in copies]))
                        if best is None or score < best[0]:
                            best = (score, d[a]["true"])
                        if best[0] <= threshold:
                            break
                    if best is not None:
                        kept.append(best[1])
                print(f"| {name} | {threshold} | {order} | {np.mean(kept):.2f} | "
                      f"{draws / max(len(by), 1):.2f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", type=Path,
                        default=Path("model/checkpoints/gf-grasp-v1.safetensors"))
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--split", default="val")
    parser.add_argument("--objects", type=int, default=20)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("hold_rules.json"))
    parser.add_argument("--replay", type=Path, default=None,
                        help="replay the rules on a saved --out file instead of simulating")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.replay is not None:
        rows = json.loads(args.replay.read_text())
    else:
        rows = simulate(args)
        args.out.write_text(json.dumps(rows))
    replay(rows)


if __name__ == "__main__":
    main()
