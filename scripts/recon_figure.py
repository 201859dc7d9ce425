"""Figure for the README: input | field meshes | returned hand and object | ground truth.

    python scripts/recon_figure.py --checkpoint model/checkpoints/gf-recon-v1.safetensors \
        --data /work/data/default --split test --grasps 0 5 9 --out docs/figures/recon_example.png

Each row is one test grasp: the network's input crop; the field's hand (skin) and object
(blue) meshes; the fitted and refined hand model (what ``POST /reconstruct`` returns as
``hand``) with the field's object; and the ground-truth meshes, all rendered by the same
virtual camera in the hand-root-relative camera frame (looking along +z, as the real
camera, from 45 cm).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from model.geometry.render import Camera, RenderMesh, image_grid, render_meshes, save_png
from model.pipeline.reconstruct import Reconstructor, ReconstructorConfig
from training.image_dataset import ImageGraspDataset
from training.recon_eval import ground_truth

SKIN, BLUE = (0.86, 0.67, 0.55, 1.0), (0.25, 0.4, 0.85, 1.0)
SIZE = 256


def _view(meshes: list[RenderMesh], target: np.ndarray) -> np.ndarray:
    eye = target - np.array([0.0, 0.0, 0.45])  # the camera looks along +z (OpenCV axes)
    camera = Camera.look_at(eye, target, up=(0.0, -1.0, 0.0), fov_deg=40.0, width=SIZE,
                            height=SIZE)
    return render_meshes(meshes, camera, background=(255, 255, 255)).rgb


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--split", default="test")
    parser.add_argument("--grasps", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--resolution", type=int, default=64)
    parser.add_argument("--out", type=Path, default=Path("docs/figures/recon_example.png"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    rec = Reconstructor.from_checkpoint(args.checkpoint,
                                        config=ReconstructorConfig(resolution=args.resolution))
    ds = ImageGraspDataset(args.data, args.split, extra_keys=(
        "global_orient", "hand_pose", "betas", "transl", "object_index"))
    ids = [o["id"] for o in json.loads((args.data / "manifest.json").read_text())["objects"]]
    tiles = []
    for i in args.grasps:
        gt = ground_truth(ds, i, rec.hand, {}, ids)
        res = rec.reconstruct(gt["image"], box=gt["box"], fit_hand=True, seed=i)
        crop, _ = rec.preprocess(gt["image"], gt["box"])
        crop_img = (crop[0].numpy().transpose(1, 2, 0) * 255).astype(np.uint8)
        tiles.append(np.asarray(Image.fromarray(crop_img).resize((SIZE, SIZE))))
        target = gt["hand_vertices"].mean(0) * 0.5 + gt["object_vertices"].mean(0) * 0.5
        pred = [RenderMesh(res.object_vertices, res.object_faces, BLUE),
                RenderMesh(res.hand_vertices, res.hand_faces, SKIN)]
        pred = [m for m in pred if len(m.faces)]
        tiles.append(_view(pred, target))
        fitted = [RenderMesh(res.object_vertices, res.object_faces, BLUE)]
        if res.hand is not None:
            fitted.append(RenderMesh(res.hand.vertices, res.hand.faces, SKIN))
        tiles.append(_view([m for m in fitted if len(m.faces)], target))
        truth = [RenderMesh(gt["object_vertices"], gt["object_faces"], BLUE),
                 RenderMesh(gt["hand_vertices"], gt["hand_faces"], SKIN)]
        tiles.append(_view(truth, target))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    save_png(args.out, image_grid(tiles, cols=4))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
