"""The returned hand of one reconstruction checkpoint under several refinement settings.

One reconstruction and fit per image (``refine=False``), then
``Reconstructor.refine_result`` under each ``--variant LABEL=JSON`` (overrides of the
Reconstructor's default :class:`model.pipeline.refine.RefineConfig`, ``RECON_REFINE``), so
every row refines the same fitted hands. Prints the aligned and unaligned rows (the
unrefined ``MANO`` row first); ``--out`` writes the per-image values as JSON::

    python scripts/recon_refine_sweep.py --data /work/data/default --split val --range 0:20 \\
        --variant 'default={}' --variant 'reach2={"contact_reach_m": 0.02}'

(session 18's reach comparison, docs/MODEL_CARD.md, section gf-recon-v1).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import torch
from recon_fit_sweep import parse_variant  # scripts/, beside this file

from model.pipeline.reconstruct import Reconstructor
from model.pipeline.refine import RefineConfig
from training.image_dataset import ImageGraspDataset
from training.recon_eval import _fitted_row, _Row, _samples, ground_truth

CHAMFER_POINTS = 30_000
SHOWN = ("hand CD mean cm2", "hand CD median cm2", "joint error cm", "intersection volume cm3",
         "intersection depth cm", "contact ratio %")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", type=Path,
                        default=Path("model/checkpoints/gf-recon-v1.safetensors"))
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--split", default="val")
    parser.add_argument("--range", default="0:20", help="images LO:HI of the split")
    parser.add_argument("--variant", type=lambda v: parse_variant(v, RefineConfig),
                        action="append", required=True)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    lo, hi = (int(x) for x in args.range.split(":"))
    if not 0 <= lo < hi:
        parser.error(f"--range must be LO:HI with 0 <= LO < HI, got {args.range}")
    torch.set_num_threads(max(1, args.threads))
    rec = Reconstructor.from_checkpoint(args.checkpoint)
    base = rec.config.refine_config
    ds = ImageGraspDataset(args.data, args.split, augment=False, max_grasps=hi,
                           extra_keys=("global_orient", "hand_pose", "betas", "transl",
                                       "object_index"))
    manifest = json.loads((args.data / "manifest.json").read_text())
    object_ids = [o["id"] for o in manifest["objects"]]
    meshes: dict = {}
    rows = {label: _Row() for label in ["MANO", *(v[0] for v in args.variant)]}
    start = time.time()
    for i in range(lo, len(ds)):
        gt = ground_truth(ds, i, rec.hand, meshes, object_ids)
        gt_hand = _samples(gt["hand_vertices"], gt["hand_faces"], CHAMFER_POINTS, i)
        res = rec.reconstruct(gt["image"], fit_hand=True, box=gt["box"], seed=i, refine=False)
        if res.hand is None or not len(res.object_faces):
            print(f"{i}: no fitted hand or no object mesh, skipped", flush=True)
            continue
        _fitted_row(rows["MANO"], res, gt, gt_hand, CHAMFER_POINTS, i, 0.0)
        for label, overrides in args.variant:
            rec.config.refine_config = replace(base, **overrides)
            _fitted_row(rows[label], rec.refine_result(res, seed=i), gt, gt_hand,
                        CHAMFER_POINTS, i, 0.0)
        rec.config.refine_config = base
        print(f"{i + 1 - lo}/{len(ds) - lo} images", flush=True)
    for aligned in (True, False):
        print("aligned" if aligned else "unaligned")
        for label, row in rows.items():
            summary = row.summary(aligned)
            print(f"  {label:14s}", {k: round(summary[k], 3) for k in SHOWN
                                     if isinstance(summary.get(k), float)})
    print(f"{time.time() - start:.0f} s")
    if args.out:
        keys = ("hand_cd", "hand_cd_aligned", "joints", "joints_aligned", "volume", "depth",
                "contact")
        args.out.write_text(json.dumps({label: {k: [float(x) for x in getattr(row, k)]
                                                for k in keys} for label, row in rows.items()}))


if __name__ == "__main__":
    main()
