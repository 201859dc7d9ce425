"""Single-image reconstruction evaluation: the paper's Table 2 layout on a dataset split.

For every grasp of the split (its first render, cropped as at validation: the 1.3 × square
around the projected hand and object), each checkpoint reconstructs hand and object
(:class:`model.pipeline.reconstruct.Reconstructor`). Rows, per checkpoint: the field's
meshes (``GF``, ``GF-2De``, ``+L`` from the checkpoint's config) and, when the hand is
fitted, the fitted hand model (``… -MANO``, the paper's GF-MANO; fitted to the field's hand
surface and to the network's joint head where it has one) and that hand refined against the
field's object mesh (``… -MANO+R``, beyond the paper:
:meth:`~model.pipeline.reconstruct.Reconstructor.refine_result`).

Columns (the paper's units):

- hand Chamfer mean / median (cm²): predicted vs ground-truth hand surface, 30,000 samples
  each (:func:`model.metrics.reconstruction.chamfer_distance_cm2`);
- joint error (cm): the fitted hand's 21 keypoints vs the ground truth (MANO rows only);
- intersection volume (cm³, 0.5 cm voxels) and depth (cm), contact ratio (%): predicted
  hand vs predicted object (a property of the prediction, the same in both tables);
- object Chamfer mean / median (cm²) (field rows only).

Two tables: **aligned** (the paper's protocol: a scale and a translation of the prediction
fitted to the ground-truth hand by minimising their Chamfer distance, the same transform
applied to the predicted object and joints) and **unaligned** (raw, hand-root-relative).
Ground truth is in the same frame as the prediction: camera axes, the true wrist at the
origin, metres. A grasp whose field has no hand surface counts as a failure ("no hand",
not in the means); one with a hand but no object surface ("no object") is in the hand
columns only.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from model.geometry.sampling import sample_surface
from model.hand import HandModel
from model.metrics.reconstruction import (
    align_scale_translation,
    chamfer_distance_cm2,
    mean_joint_error_cm,
)
from model.pipeline.image_io import project_points, tight_box
from model.pipeline.reconstruct import Reconstructor
from model.pipeline.refine import RefineConfig
from model.pipeline.results import ReconstructionResult
from training.dataset import dataset_object_ids
from training.image_dataset import ImageGraspDataset, camera_root_transform

COLUMNS = ("hand CD mean cm2", "hand CD median cm2", "joint error cm", "intersection volume cm3",
           "intersection depth cm", "contact ratio %", "object CD mean cm2",
           "object CD median cm2")
PAPER_ROWS = {  # ObMan, the paper's Table 2 (a); None where the paper gives no number
    "GF (paper)": (0.419, 0.283, None, 0.65, 0.32, 90.8, 12.8, 6.4),
    "GF-2De+L (paper)": (0.384, 0.237, None, 0.23, 0.20, 69.6, 11.7, 5.9),
    "GF-MANO (paper)": (0.405, 0.272, 1.13, 0.59, 0.27, 83.3, None, None),
}


def variant_label(config: dict[str, Any]) -> str:
    """``GF``, ``GF-2De`` with ``+L`` when penetration or contact losses were on, and
    ``(known object)`` for the FHB-style variant, from a checkpoint's config."""
    model = config.get("model", {})
    label = "GF-2De" if int((model.get("decoder") or {}).get("branches", 1)) == 2 else "GF"
    losses = config.get("losses", {})
    if any(float((losses.get(k) or {}).get("weight", 0.0)) > 0 and
           (losses.get(k) or {}).get("start") is not None for k in ("penetration", "contact")):
        label += "+L"
    if model.get("known_object"):
        label += " (known object)"
    return label


@dataclass
class _Row:
    hand_cd: list[float] = field(default_factory=list)
    hand_cd_aligned: list[float] = field(default_factory=list)
    joints: list[float] = field(default_factory=list)
    joints_aligned: list[float] = field(default_factory=list)
    volume: list[float] = field(default_factory=list)
    depth: list[float] = field(default_factory=list)
    contact: list[bool] = field(default_factory=list)
    object_cd: list[float] = field(default_factory=list)
    object_cd_aligned: list[float] = field(default_factory=list)
    failed: int = 0  # no hand surface
    no_object: int = 0  # a hand but no object surface (no object CD, contact, intersection)
    seconds: list[float] = field(default_factory=list)

    def summary(self, aligned: bool) -> dict[str, float | int | None]:
        def stat(values: Sequence[float], fn: Callable[[Any], Any]) -> float | None:
            return float(fn(values)) if len(values) else None

        hand = self.hand_cd_aligned if aligned else self.hand_cd
        obj = self.object_cd_aligned if aligned else self.object_cd
        joints = self.joints_aligned if aligned else self.joints
        return {
            "hand CD mean cm2": stat(hand, np.mean), "hand CD median cm2": stat(hand, np.median),
            "joint error cm": stat(joints, np.mean),
            "intersection volume cm3": stat(self.volume, np.mean),
            "intersection depth cm": stat(self.depth, np.mean),
            "contact ratio %": None if not self.contact else 100.0 * float(np.mean(self.contact)),
            "object CD mean cm2": stat(obj, np.mean), "object CD median cm2": stat(obj, np.median),
            "count": len(hand), "failed": self.failed, "no object": self.no_object,
            "seconds per image": stat(self.seconds, np.mean),
        }


def _samples(vertices: NDArray, faces: NDArray, n: int, seed: int) -> NDArray[np.float64]:
    return np.asarray(sample_surface(np.asarray(vertices, np.float64),
                                     np.asarray(faces, np.int64), n, seed)[0])


def ground_truth(ds: ImageGraspDataset, i: int, hand: HandModel, object_meshes: dict[str, Any],
                 object_ids: list[str]) -> dict[str, Any]:
    """Image (view 0), tight box, and GT hand / object meshes and joints of grasp ``i`` in the
    hand-root camera frame (metres)."""
    arr, g = ds.grasp(i)
    wrist = np.asarray(arr["hand_joints"][g][0], np.float64)
    rot, shift = camera_root_transform(arr["cam_T"][g][0], wrist)
    with torch.no_grad():
        out = hand(*[torch.tensor(np.asarray(arr[k][g], np.float32)).reshape(1, -1)
                     for k in ("global_orient", "hand_pose", "betas", "transl")])
    hand_v = out.vertices[0].numpy().astype(np.float64) @ rot.T + shift
    oid = object_ids[int(arr["object_index"][g])]
    if oid not in object_meshes:
        with np.load(ds.root / "objects" / f"{oid}.npz", allow_pickle=False) as data:
            object_meshes[oid] = (np.asarray(data["vertices"], np.float64),
                                  np.asarray(data["faces"], np.int64))
    obj_v, obj_f = object_meshes[oid]
    pts = np.concatenate([arr["hand_points"][g][::4], arr["object_points"][g][::4]])
    box = tight_box(project_points(pts.astype(np.float64), arr["cam_K"][g][0], arr["cam_T"][g][0]))
    return {"image": np.asarray(arr["rgb"][g][0]), "box": box,
            "hand_vertices": hand_v, "hand_faces": np.asarray(hand.faces, np.int64),
            "joints": np.asarray(arr["hand_joints"][g], np.float64) @ rot.T + shift,
            "object_vertices": obj_v @ rot.T + shift, "object_faces": obj_f,
            # the known-object variant's input: surface points in the object's own frame
            "object_points": np.asarray(arr["object_points"][g], np.float64)}


def _fitted_row(row: _Row, res: ReconstructionResult, gt: dict[str, Any], gt_hand: NDArray,
                chamfer_points: int, seed: int, seconds: float) -> None:
    """Add one fitted hand (``res.hand``, not None) to a MANO row."""
    assert res.hand is not None
    fit_pts = _samples(res.hand.vertices, res.hand.faces, chamfer_points, seed)
    fit_align = align_scale_translation(fit_pts, gt_hand, correspondences=False)
    row.hand_cd.append(chamfer_distance_cm2(fit_pts, gt_hand))
    row.hand_cd_aligned.append(chamfer_distance_cm2(fit_align.aligned, gt_hand))
    row.joints.append(mean_joint_error_cm(res.hand.joints, gt["joints"]))
    row.joints_aligned.append(mean_joint_error_cm(fit_align.apply(res.hand.joints), gt["joints"]))
    if res.fitted_metrics is not None:
        row.volume.append(res.fitted_metrics.intersection_volume_cm3)
        row.depth.append(res.fitted_metrics.penetration_depth_cm)
        row.contact.append(res.fitted_metrics.in_contact)
    else:
        row.no_object += 1
    row.seconds.append(seconds)


def evaluate_reconstruction(models: dict[str, Reconstructor], root: str | Path,
                            split: str = "test", max_grasps: int | None = None,
                            chamfer_points: int = 30_000, seed: int = 0,
                            progress: Callable[[str], Any] | None = None,
                            refine_variants: Mapping[str, RefineConfig] | None = None,
                            ) -> dict[str, Any]:
    """Fill the Table-2 rows for ``models`` (label -> Reconstructor) on ``split``.

    ``refine_variants`` (name -> RefineConfig) adds a row ``{label}-MANO+R {name}`` per
    model and variant: the same fitted hand as ``{label}-MANO+R``, refined with that
    config instead of the model's own (paired comparisons of the refinement).

    Returns
    -------
    dict
        ``columns``, ``aligned`` and ``unaligned`` (row label -> column -> value, plus
        ``count``, ``failed`` and ``seconds per image``), ``paper`` rows, ``grasps``.
    """
    root = Path(root)
    ds = ImageGraspDataset(root, split, augment=False, max_grasps=max_grasps,
                           extra_keys=("global_orient", "hand_pose", "betas", "transl",
                                       "object_index"))
    object_ids = dataset_object_ids(root)
    hand = next(iter(models.values())).hand
    meshes: dict[str, Any] = {}
    rows: dict[str, _Row] = {}
    for i in range(len(ds)):
        gt = ground_truth(ds, i, hand, meshes, object_ids)
        gt_hand = _samples(gt["hand_vertices"], gt["hand_faces"], chamfer_points, seed + i)
        gt_obj = _samples(gt["object_vertices"], gt["object_faces"], chamfer_points, seed + i)
        for label, rec in models.items():
            t = time.perf_counter()
            obj_pts = gt["object_points"] if rec.needs_object else None
            res = rec.reconstruct(gt["image"], object_points=obj_pts, fit_hand=True,
                                  box=gt["box"], seed=seed + i, refine=False)
            seconds = time.perf_counter() - t
            gf = rows.setdefault(label, _Row())
            mano = rows.setdefault(f"{label}-MANO", _Row())
            refined = rows.setdefault(f"{label}-MANO+R", _Row())
            variants = {name: (config, rows.setdefault(f"{label}-MANO+R {name}", _Row()))
                        for name, config in (refine_variants or {}).items()}
            gf.seconds.append(seconds)
            if len(res.hand_faces) == 0:
                for row in (gf, mano, refined, *(r for _, r in variants.values())):
                    row.failed += 1
                continue
            pred_hand = _samples(res.hand_vertices, res.hand_faces, chamfer_points, seed + i)
            align = align_scale_translation(pred_hand, gt_hand, correspondences=False)
            gf.hand_cd.append(chamfer_distance_cm2(pred_hand, gt_hand))
            gf.hand_cd_aligned.append(chamfer_distance_cm2(align.aligned, gt_hand))
            if len(res.object_faces):
                pred_obj = _samples(res.object_vertices, res.object_faces, chamfer_points, seed + i)
                gf.object_cd.append(chamfer_distance_cm2(pred_obj, gt_obj))
                gf.object_cd_aligned.append(chamfer_distance_cm2(align.apply(pred_obj), gt_obj))
            else:
                gf.no_object += 1
            if res.metrics is not None:
                gf.volume.append(res.metrics.intersection_volume_cm3)
                gf.depth.append(res.metrics.penetration_depth_cm)
                gf.contact.append(res.metrics.in_contact)
            if res.hand is None:
                for row in (mano, refined, *(r for _, r in variants.values())):
                    row.failed += 1
                continue
            _fitted_row(mano, res, gt, gt_hand, chamfer_points, seed + i, seconds)
            t = time.perf_counter()
            _fitted_row(refined, rec.refine_result(res, seed=seed + i), gt, gt_hand,
                        chamfer_points, seed + i, seconds + time.perf_counter() - t)
            for config, row in variants.values():
                t = time.perf_counter()
                _fitted_row(row, rec.refine_result(res, seed=seed + i, config=config), gt,
                            gt_hand, chamfer_points, seed + i, seconds + time.perf_counter() - t)
        if progress is not None:
            progress(f"{i + 1}/{len(ds)} grasps")
    return {
        "columns": list(COLUMNS),
        "aligned": {k: r.summary(True) for k, r in rows.items()},
        "unaligned": {k: r.summary(False) for k, r in rows.items()},
        "paper": {k: dict(zip(COLUMNS, v, strict=True)) for k, v in PAPER_ROWS.items()},
        "grasps": len(ds), "split": split, "data": str(root), "chamfer_points": chamfer_points,
    }


def _cell(value: Any) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    return f"{value:.3g}" if isinstance(value, float) else str(value)


def markdown_tables(report: dict[str, Any]) -> str:
    """Both tables (aligned as the paper, then unaligned) and the paper's rows, Markdown."""
    cols = report["columns"]
    out: list[str] = []
    for key, title in (("aligned", "scale + translation aligned (paper protocol)"),
                       ("unaligned", "unaligned (hand-root-relative, camera axes)")):
        out += [f"**{report['split']} split, {report['grasps']} grasps, {title}**", "",
                "| model | " + " | ".join(cols) + " | n | no hand | no object |",
                "|---|" + "---|" * (len(cols) + 3)]
        for label, row in report[key].items():
            out.append(f"| {label} | " + " | ".join(_cell(row.get(c)) for c in cols)
                       + f" | {row['count']} | {row['failed']} | {row['no object']} |")
        out.append("")
    out += ["Paper (ObMan, aligned):", "", "| model | " + " | ".join(cols) + " |",
            "|---|" + "---|" * len(cols)]
    for label, row in report["paper"].items():
        out.append(f"| {label} | " + " | ".join(_cell(row.get(c)) for c in cols) + " |")
    return "\n".join(out) + "\n"


def save_reconstruction_report(report: dict[str, Any], out: str | Path,
                               stem: str = "eval_reconstruct") -> tuple[Path, Path]:
    """Write ``stem.json`` and ``stem.md`` under ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    json_path, md_path = out / f"{stem}.json", out / f"{stem}.md"
    json_path.write_text(json.dumps(report, indent=2, default=float))
    md_path.write_text(markdown_tables(report))
    return json_path, md_path
