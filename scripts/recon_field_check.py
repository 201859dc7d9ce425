"""Does a reconstruction checkpoint's field have a hand and an object inside? (no meshing)

For the first ``--grasps`` grasps of a split (view 0, the validation crop), the network is
queried at the grasp's stored query points (hand-root camera frame) and, per SDF, the
script reports the share of images whose predicted SDF goes negative anywhere, the
inside-IoU between predicted and true inside sets, and the unclamped-free sign accuracy.
A field whose object SDF never goes negative gives no object mesh, whatever its L1::

    python scripts/recon_field_check.py --checkpoint runs/x/last.safetensors \\
        --data /work/data/small --split val --grasps 32 --threads 1
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch


def field_check(checkpoint: str | Path, data: str | Path, split: str = "val", grasps: int = 32,
                queries: int = 8192) -> dict[str, Any]:
    """Per-SDF inside statistics of ``checkpoint`` on ``grasps`` images of ``split``.

    Returns
    -------
    dict
        For ``hand`` and ``object``: ``images_with_inside`` (share of images with a
        negative predicted SDF at some query), ``iou`` (mean inside IoU), ``sign_acc``
        (mean sign accuracy), ``true_inside`` and ``pred_inside`` (mean shares of queries).
    """
    from model.checkpoint import load_checkpoint
    from training.image_dataset import ImageGraspDataset

    loaded = load_checkpoint(checkpoint)
    net = loaded.model.eval()
    dcfg = (loaded.metadata.get("config") or {}).get("data", {})
    ds = ImageGraspDataset(data, split, image_size=int(dcfg.get("image_size", 128)),
                           queries_per_grasp=queries,
                           object_points=int(dcfg.get("object_points", 1024)),
                           augment=False, max_grasps=grasps)
    stats: dict[str, dict[str, list[float]]] = {
        k: {"images_with_inside": [], "iou": [], "sign_acc": [], "true_inside": [],
            "pred_inside": []} for k in ("hand", "object")}
    with torch.no_grad():
        for i in range(len(ds)):
            item = ds[i]
            obj = item["object_points"][None] if getattr(net, "needs_object", False) else None
            out = net(item["image"][None], item["query_points"][None], obj)
            for key in ("hand", "object"):
                pred = out[f"{key}_sdf"][0].float() < 0
                true = item[f"{key}_sdf"] < 0
                union = float((pred | true).sum())
                s = stats[key]
                s["images_with_inside"].append(float(pred.any()))
                s["iou"].append(float((pred & true).sum()) / union if union else 1.0)
                s["sign_acc"].append(float((pred == true).float().mean()))
                s["true_inside"].append(float(true.float().mean()))
                s["pred_inside"].append(float(pred.float().mean()))
    return {key: {name: float(np.mean(v)) for name, v in s.items()} for key, s in stats.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--data", required=True)
    parser.add_argument("--split", default="val")
    parser.add_argument("--grasps", type=int, default=32)
    parser.add_argument("--queries", type=int, default=8192)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    report = field_check(args.checkpoint, args.data, args.split, args.grasps, args.queries)
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
