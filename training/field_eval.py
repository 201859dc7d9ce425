"""Field-level evaluation of a GF-VAE checkpoint on a dataset split (model card figures).

Three figures, each on the split's grasps:

* **clamped L1 near the hand** (mm): the VAE reconstruction (posterior mean
  latent from the object and hand clouds) at query points whose true
  |hand SDF| < 1 cm, clamp δ = 1 cm, in metres;
* **part accuracy within 1 cm of the hand** (%): argmax of the part head
  against the nearest-face part label;
* **prior draws that decode to a hand** (%): latents drawn from the prior,
  meshed (adaptive, 64³-equivalent), counted when the largest component is
  hand-sized (bounding-box diagonal 12–35 cm), holds ≥ 90 % of the extracted
  surface (connected) and comes within 2 cm of the object's surface points.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from model.geometry.frames import GF_SCALE


@dataclass
class FieldReport:
    grasps: int
    clamped_l1_hand_mm: float
    clamped_l1_object_mm: float
    part_accuracy_percent: float
    prior_draws: int
    prior_hand_percent: float
    prior_failures: dict[str, int]
    # Spread of the hand posterior means over the evaluated grasps (mean per-dimension std):
    # 0 means a collapsed hand encoder, whose latent says nothing about the grasp.
    posterior_std: float = float("nan")
    # Per-grasp mean joint error of a skeleton-aware part head (``part_joints``), mm.
    joint_error_mm: float = float("nan")
    # Spread of the object codes over the evaluated objects (mean per-dimension std): 0
    # means a collapsed object encoder, whose code is the same for every cloud (v1.3).
    object_code_std: float = float("nan")

    def as_dict(self) -> dict:
        return asdict(self)


def evaluate_field(checkpoint: Path, data: Path, split: str = "test", max_grasps: int = 64,
                   draws_per_object: int = 4, max_objects: int = 16, seed: int = 0,
                   resolution: int = 64) -> FieldReport:
    """Compute the three figures (see module docstring)."""
    import trimesh

    from model.checkpoint import load_checkpoint
    from model.geometry.meshing import extract_mesh
    from model.pipeline.field import LatentField, hand_frame_bounds, meshing_bounds
    from training.dataset import GraspShardDataset
    from training.losses import joint_distance

    torch.manual_seed(seed)
    net = load_checkpoint(checkpoint).model.eval()
    has_frame = bool(getattr(net, "has_frame", False))
    ds = GraspShardDataset(data, split, queries_per_grasp=8192, object_points=1024,
                           hand_points=1024, rotate=False, seed=seed, max_grasps=max_grasps,
                           with_frame=has_frame)
    delta = 0.01 * GF_SCALE
    l1_h, l1_o, correct, total = [], [], 0, 0
    hand_means: list[torch.Tensor] = []
    joint_err: list[float] = []
    with torch.no_grad():
        for i in range(len(ds)):
            item = ds[i]
            obj = item["object_points"][None]
            frame = (item["hand_rotation"][None], item["wrist"][None]) if has_frame else None
            joints = item["joints"][None] if "joints" in item else None
            latent = net.posterior_latent(obj, item["hand_points"][None], frame, joints)
            hand_means.append(latent[0, :net.hand_latent_dim])
            out = net.decode(item["query_points"][None], latent)
            if "hand_joints" in out and frame is not None:
                joint_err.append(float(joint_distance(out["hand_joints"], item["joints"][None],
                                                      *frame)) / GF_SCALE)
            gt_h, gt_o = item["hand_sdf"], item["object_sdf"]
            near_h = gt_h.abs() < delta
            near_o = gt_o.abs() < delta
            pred_h = out["hand_sdf"][0].clamp(-delta, delta)
            pred_o = out["object_sdf"][0].clamp(-delta, delta)
            l1_h.append(float((pred_h - gt_h.clamp(-delta, delta)).abs()[near_h].mean()) / GF_SCALE)
            l1_o.append(float((pred_o - gt_o.clamp(-delta, delta)).abs()[near_o].mean()) / GF_SCALE)
            labels = item["hand_part"]
            valid = (labels >= 0) & near_h
            correct += int((out["part_logits"][0].argmax(-1)[valid] == labels[valid]).sum())
            total += int(valid.sum())
    # Prior draws, one object cloud per distinct object of the split.
    seen: dict[bytes, torch.Tensor] = {}
    for i in range(len(ds)):
        obj = ds[i]["object_points"]
        key = np.round(obj.numpy().mean(axis=0), 4).tobytes() + np.round(
            np.ptp(obj.numpy(), axis=0), 3).tobytes()
        seen.setdefault(key, obj)
        if len(seen) >= max_objects:
            break
    ok, draws = 0, 0
    failures = {"no_surface": 0, "size": 0, "fragmented": 0, "far_from_object": 0}
    codes: list[torch.Tensor] = []
    with torch.no_grad():
        for k, obj in enumerate(seen.values()):
            code = net.encode_object(obj[None])
            codes.append(code[0])
            latents = net.sample_latent(code, draws_per_object, seed + k)
            bounds = meshing_bounds(obj.numpy())
            for latent in latents:
                draws += 1
                field = LatentField(net, latent, bf16=False)
                box = hand_frame_bounds(net, latent, bounds)
                mesh = extract_mesh(field.sdf("hand_sdf"), box, resolution=resolution,
                                    initial_resolution=32, keep_largest=False)
                if len(mesh.faces) == 0:
                    failures["no_surface"] += 1
                    continue
                m = trimesh.Trimesh(mesh.vertices / GF_SCALE, mesh.faces, process=False)
                largest = max(m.split(only_watertight=False), key=lambda p: len(p.faces))
                diag = float(np.linalg.norm(np.ptp(largest.vertices, axis=0)))
                if not 0.12 <= diag <= 0.35:
                    failures["size"] += 1
                    continue
                parts = m.split(only_watertight=False)
                if len(parts) and max(len(p.faces) for p in parts) < 0.9 * len(m.faces):
                    failures["fragmented"] += 1
                    continue
                from scipy.spatial import cKDTree

                dist, _ = cKDTree(obj.numpy() / GF_SCALE).query(m.vertices)
                if float(dist.min()) > 0.02:
                    failures["far_from_object"] += 1
                    continue
                ok += 1
    return FieldReport(
        grasps=len(ds),
        clamped_l1_hand_mm=1000 * float(np.mean(l1_h)) if l1_h else float("nan"),
        clamped_l1_object_mm=1000 * float(np.mean(l1_o)) if l1_o else float("nan"),
        part_accuracy_percent=100 * correct / max(total, 1),
        prior_draws=draws,
        prior_hand_percent=100 * ok / max(draws, 1),
        prior_failures=failures,
        posterior_std=(float(torch.stack(hand_means).std(dim=0).mean())
                       if len(hand_means) > 1 else float("nan")),
        joint_error_mm=1000 * float(np.mean(joint_err)) if joint_err else float("nan"),
        object_code_std=(float(torch.stack(codes).std(dim=0).mean())
                         if len(codes) > 1 else float("nan")),
    )
