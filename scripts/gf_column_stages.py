"""Where the GF column loses stability: the bank hand a latent came from, the field's
decoded hand mesh, and the hand fitted to it, each simulated on the true object mesh.

::

    python scripts/gf_column_stages.py --data /work/data/default --split val --objects 10 \\
        --out stages.jsonl

For each object (evenly spaced over the split, seeds and clouds as ``graspfield eval``), the
GF column's five picks (grasp seeds ``1000 i + k``, k = 0..4) are decoded and fitted as the
Generator does (no refinement). Writes one JSON line per grasp (displacements in cm, the
fit's distance to the stored hand in mm, depth / volume / fingers of the stored and fitted
hands) and prints the means. Session 17, 10 val objects: stored 1.42 cm, field mesh 2.93,
fitted 2.56 (docs/MODEL_CARD.md, "Session 17").
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", default="model/checkpoints/gf-grasp-v1.safetensors")
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--split", default="val")
    parser.add_argument("--objects", type=int, default=10)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    from model.geometry.frames import GF_SCALE
    from model.geometry.sampling import sample_surface
    from model.metrics.simulation import ObjectSimulation
    from model.pipeline.evaluation import CLOUD_POINTS, dataset_objects, grasp_metrics
    from model.pipeline.field import meshing_bounds
    from model.pipeline.generator import Generator, _attempt_position

    gen = Generator.from_checkpoint(args.checkpoint)
    faces = np.asarray(gen.hand.faces)
    parts = np.asarray(gen.hand.vertex_parts)
    gravity = np.array([0.0, 0.0, -9.8])
    records = []
    with open(args.out, "w") as fh:
        for i, obj in enumerate(dataset_objects(args.data, args.split, args.objects)):
            t0 = time.time()
            obj_seed = 1000 * i
            cloud = sample_surface(obj.vertices, obj.faces, CLOUD_POINTS, obj_seed)[0]
            centre, centred, code, latent = gen.encode_object(cloud, obj_seed)
            obj_sdf = gen.object_sdf(centred, latent)
            with torch.no_grad():
                bank = gen._bank_candidates(code, centred, obj_sdf, whole_hands=True,
                                            gravity=gravity)
            if bank.hands_m is None:
                raise SystemExit("this checkpoint's bank stores no hand poses")
            ok = bank.eligible
            rows = [int(ok[_attempt_position(len(ok), obj_seed + k, 0)]) for k in range(5)]
            cands = gen._decode_fit_refine(bank.latents[rows], [obj_seed + k for k in range(5)],
                                           meshing_bounds(centred * GF_SCALE), False,
                                           lambda sdf=obj_sdf: sdf, {})
            true_v = obj.vertices - centre
            with ObjectSimulation(true_v, obj.faces) as world:
                for k, (row, c) in enumerate(zip(rows, cands, strict=True)):
                    if c is None:
                        continue
                    stored = bank.hands_m[row]
                    fit_v = c.fit_vertices.double().numpy()
                    mesh_v = c.decoded.vertices_m.astype(np.float64)
                    mesh_f = np.asarray(c.decoded.faces, np.int64)
                    rec = {"object": obj.object_id, "k": k, "row": row,
                           "stored_sim": world.displacement(stored, faces).displacement_cm,
                           "mesh_sim": world.displacement(mesh_v, mesh_f).displacement_cm,
                           "fit_sim": world.displacement(fit_v, faces).displacement_cm,
                           "fit_error_mm": 1000 * float(c.fit_error),
                           "fit_vs_stored_mm": 1000 * float(
                               np.linalg.norm(fit_v - stored, axis=1).mean())}
                    for name, v in (("stored", stored), ("fit", fit_v)):
                        m = grasp_metrics(v, faces, parts, true_v, obj.faces)
                        rec[f"{name}_depth"] = m.penetration_depth_cm
                        rec[f"{name}_vol"] = m.intersection_volume_cm3
                        rec[f"{name}_fingers"] = m.fingers_in_contact
                    rec = {key: float(v) if isinstance(v, np.floating) else v
                           for key, v in rec.items()}
                    records.append(rec)
                    fh.write(json.dumps(rec) + "\n")
            print(f"{i} {obj.object_id} {time.time() - t0:.1f} s", flush=True)
    for key in ("stored_sim", "mesh_sim", "fit_sim", "fit_error_mm", "fit_vs_stored_mm",
                "stored_fingers", "fit_fingers", "stored_depth", "fit_depth"):
        x = np.array([r[key] for r in records], np.float64)
        print(f"{key:18s} mean {x.mean():.2f}  median {np.median(x):.2f}  ({len(x)} grasps)")


if __name__ == "__main__":
    main()
