"""Which hand parts the field's own hand mesh touches: posterior latents vs prior draws.

    python scripts/contact_posterior_prior.py --checkpoint model/checkpoints/gf-grasp-v1.safetensors \\
        --data /work/data/small --grasps 40 --threads 2

For evenly spaced grasps of the test split: the posterior-mean latent of the grasp (its own
hand points and wrist frame) and one draw from the sampling prior for the same object
cloud are each meshed (hand SDF, adaptive, 96 points per axis), labelled by the part
head, and tested for contact (2 mm) against the true object mesh. Prints the share of
grasps with each part in contact and the mean number of fingers in contact. A gap between
the two rows is the sampling prior's, not the decoder's.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--split", default="test")
    parser.add_argument("--grasps", type=int, default=40)
    parser.add_argument("--resolution", type=int, default=96)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    from scipy.spatial import cKDTree

    from model.checkpoint import load_checkpoint
    from model.config import GF_SCALE
    from model.geometry.meshing import extract_mesh
    from model.geometry.sampling import sample_surface
    from model.hand import PART_NAMES
    from model.metrics.contact import contact_report
    from model.pipeline.evaluation import dataset_objects
    from model.pipeline.field import LatentField, hand_frame_bounds, meshing_bounds
    from training.dataset import GraspShardDataset

    net = load_checkpoint(args.checkpoint).model.eval()
    if not getattr(net, "has_frame", False):
        raise SystemExit(f"{args.checkpoint}: not a hand-frame grasping field")
    objs = dataset_objects(args.data, args.split)
    trees = [cKDTree(sample_surface(o.vertices, o.faces, 2000, 0)[0]) for o in objs]
    ds = GraspShardDataset(args.data, args.split, queries_per_grasp=16, object_points=1024,
                           hand_points=1024, rotate=False, seed=0, with_frame=True)
    rows: dict[str, list[list[float]]] = {"posterior": [], "prior": []}
    fingers: dict[str, list[int]] = {"posterior": [], "prior": []}
    picks = np.unique(np.linspace(0, len(ds) - 1, min(args.grasps, len(ds))).astype(int))
    with torch.no_grad():
        for n, i in enumerate(picks):
            item = ds[int(i)]
            cloud = item["object_points"]
            # The dataset's GF frame is the object frame x GF_SCALE: find the grasp's object.
            obj = objs[int(np.argmin([t.query(cloud.numpy() / GF_SCALE)[0].mean()
                                      for t in trees]))]
            frame = (item["hand_rotation"][None], item["wrist"][None])
            latents = {
                "posterior": net.posterior_latent(cloud[None], item["hand_points"][None], frame,
                                                  item["joints"][None])[0],
                "prior": net.sample_latent(net.encode_object(cloud[None]), 1, n)[0],
            }
            bounds = meshing_bounds(cloud.numpy())
            for name, latent in latents.items():
                field = LatentField(net, latent)
                mesh = extract_mesh(field.sdf("hand_sdf"), hand_frame_bounds(net, latent, bounds),
                                    resolution=args.resolution, initial_resolution=32)
                if len(mesh.faces) == 0:
                    continue
                labels = np.argmax(field.evaluate(mesh.vertices).part_logits, 1)
                rep = contact_report(mesh.vertices / GF_SCALE, mesh.faces, labels,
                                     obj.vertices, obj.faces)
                rows[name].append([float(rep.per_part[p]) for p in PART_NAMES])
                fingers[name].append(rep.fingers_in_contact)
    print(f"{len(picks)} {args.split} grasps; share with each part in contact (%)")
    print(f"{'':10s} " + " ".join(f"{p:>7s}" for p in PART_NAMES) + "  fingers  meshes")
    for name, table in rows.items():
        share = 100 * np.asarray(table).mean(0) if table else np.full(len(PART_NAMES), np.nan)
        print(f"{name:10s} " + " ".join(f"{v:7.0f}" for v in share)
              + f"  {np.mean(fingers[name]) if table else float('nan'):7.2f}  {len(table):6d}")


if __name__ == "__main__":
    main()
