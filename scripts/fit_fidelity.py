"""How faithfully the Generator's decode + mesh + fit reproduce known grasps.

::

    python scripts/fit_fidelity.py --data /work/data/default --split train --grasps 30
    python scripts/fit_fidelity.py --data /work/data/default --split train --grasps 30 \\
        --set joint_head=false

For ``--grasps`` grasps evenly spaced over the split, the hand's posterior-mean latent is
taken with the grasp's *own* object (the decoder's best case: no draw, no other object),
decoded, meshed and fitted as the Generator does (no refinement), and compared with the true
hand: mean vertex distance (mm), simulation displacement of the true and the fitted hand
on the true object mesh (cm, the evaluation's pybullet protocol), fingers in contact and
penetration depth. ``--set`` takes GeneratorConfig overrides as ``graspfield eval --set``.
Session 26 (bundled v1.7, 30 training grasps): the fitted hand 7.5 mm from the true one
with the mesh alone, 3.1 mm with the field's joint head (docs/PIPELINE.md, "Fitting the
field's hand (session 26)"). A partly built split samples differently as shards are added.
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
    parser.add_argument("--checkpoint", type=Path,
                        default=Path("model/checkpoints/gf-grasp-v1.safetensors"))
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--split", default="train")
    parser.add_argument("--grasps", type=int, default=30)
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="GeneratorConfig override (repeatable)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=None, help="JSON lines, one per grasp")
    args = parser.parse_args()
    if args.grasps < 1:
        parser.error("--grasps must be >= 1")
    torch.set_num_threads(args.threads)

    from model.metrics.simulation import ObjectSimulation
    from model.pipeline.evaluation import grasp_metrics
    from model.pipeline.field import meshing_bounds
    from model.pipeline.generator import Generator
    from training.commands.evaluate import _generator_config
    from training.dataset import GraspShardDataset, dataset_object_ids, read_shard

    gen = Generator.from_checkpoint(args.checkpoint)
    gen.config = _generator_config(gen.config, args.set)
    net = gen.net
    if not getattr(net, "has_frame", False):
        raise SystemExit("this checkpoint is not a hand-frame field (its latent has no frame)")
    ds = GraspShardDataset(args.data, args.split, queries_per_grasp=0, object_points=1024,
                           hand_points=1024, max_grasps=args.grasps, with_frame=True,
                           with_params=True)
    ids = dataset_object_ids(args.data)
    faces = np.asarray(gen.hand.faces)
    parts = np.asarray(gen.hand.vertex_parts)
    records = []
    sink = open(args.out, "w") if args.out else None
    try:
        for i in range(len(ds)):
            t0 = time.time()
            s, g = ds.index[i]
            index = int(read_shard(ds.paths[s], ("object_index",))["object_index"][g])
            with np.load(args.data / "objects" / f"{ids[index]}.npz", allow_pickle=False) as z:
                obj_v = np.asarray(z["vertices"], np.float64)
                obj_f = np.asarray(z["faces"], np.int64)
            item = ds[i]
            frame = (item["hand_rotation"][None], item["wrist"][None])
            with torch.no_grad():
                latent = net.posterior_latent(item["object_points"][None],
                                              item["hand_points"][None], frame,
                                              item["joints"][None])
                true_v = gen.hand(item["global_orient"][None], item["hand_pose"][None],
                                  item["betas"][None], item["transl"][None]
                                  ).vertices[0].double().numpy()
            bounds = meshing_bounds(item["object_points"].numpy())  # items are in GF units
            cand = gen._decode_fit_refine(latent, [i], bounds, False, None, {})[0]
            if cand is None:
                print(f"{i} {ids[index]}: no hand surface decoded", flush=True)
                continue
            fit_v = cand.fit_vertices.double().numpy()
            with ObjectSimulation(obj_v, obj_f) as world:
                rec = {"object": ids[index],
                       "true_sim_cm": world.displacement(true_v, faces).displacement_cm,
                       "fit_sim_cm": world.displacement(fit_v, faces).displacement_cm}
            rec["fit_vs_true_mm"] = 1000 * float(np.linalg.norm(fit_v - true_v, axis=1).mean())
            rec["fit_error_mm"] = 1000 * float(cand.fit_error)
            for name, v in (("true", true_v), ("fit", fit_v)):
                m = grasp_metrics(v, faces, parts, obj_v, obj_f)
                rec[f"{name}_depth_cm"] = float(m.penetration_depth_cm)
                rec[f"{name}_fingers"] = float(m.fingers_in_contact)
            rec = {k: float(v) if isinstance(v, np.floating) else v for k, v in rec.items()}
            records.append(rec)
            if sink:
                sink.write(json.dumps(rec) + "\n")
            print(f"{i} {ids[index]} fit {rec['fit_vs_true_mm']:.1f} mm, "
                  f"{time.time() - t0:.1f} s", flush=True)
    finally:
        if sink:
            sink.close()
    if not records:
        raise SystemExit("no grasp decoded")
    for key in records[0]:
        if key == "object":
            continue
        x = np.array([r[key] for r in records], np.float64)
        print(f"{key:16s} mean {x.mean():.2f}  median {np.median(x):.2f}  ({len(x)} grasps)")


if __name__ == "__main__":
    main()
