"""Dataset statistics and dataset card (``graspfield data stats`` / ``data card``).

Reads only the shards' ``metrics``, ``grasp_type`` and ``object_index`` arrays
(the metrics were measured with :mod:`model.metrics` when each grasp was
accepted), so it is fast on large sets.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np

from training.data.build import GRASP_TYPE_CODES, METRIC_NAMES, iter_sidecars

TYPE_NAMES = {v: k for k, v in GRASP_TYPE_CODES.items()}
PRECISION = {GRASP_TYPE_CODES[k] for k in ("pinch", "tripod", "lateral", "quadpod")}


def _load(data: Path) -> tuple[np.ndarray, np.ndarray, list[str], list[str]]:
    metrics, types, cats, splits = [], [], [], []
    for side in iter_sidecars(data):
        if side["grasps"] == 0:
            continue
        with np.load(Path(data) / "shards" / f"{side['name']}.npz", allow_pickle=False) as z:
            metrics.append(z["metrics"])
            types.append(z["grasp_type"])
            n = len(z["grasp_type"])
        by_id = {r["id"]: r["category"] for r in side["records"]}
        counts = [r["grasps"] for r in side["records"]]
        for rid, c in zip(side["objects"], counts, strict=True):
            cats += [by_id[rid]] * c
        splits += [side["name"].split("-")[0]] * n
    if not metrics:
        return np.zeros((0, len(METRIC_NAMES))), np.zeros(0, dtype=np.uint8), [], []
    return np.concatenate(metrics), np.concatenate(types), cats, splits


def dataset_stats(data: Path) -> dict:
    """Counts and quality figures of a dataset directory."""
    metrics, types, cats, splits = _load(data)
    sidecars = list(iter_sidecars(data))
    objects = [r for s in sidecars for r in s["records"]]
    n = len(types)
    col = {name: metrics[:, i] for i, name in enumerate(METRIC_NAMES)}

    def mean(x: np.ndarray) -> float:
        return float(np.mean(x)) if len(x) else float("nan")

    return {
        "grasps": n,
        "objects": len(objects),
        "objects_with_grasps": sum(1 for r in objects if r["grasps"] > 0),
        "categories": dict(sorted(Counter(r["category"] for r in objects).items())),
        "grasps_per_category": dict(sorted(Counter(cats).items())),
        "grasps_per_type": {TYPE_NAMES[int(k)]: v
                            for k, v in sorted(Counter(types.tolist()).items())},
        "grasps_per_split": dict(sorted(Counter(splits).items())),
        "contact_percent": 100 * mean(col["in_contact"]),
        "mean_penetration_depth_cm": mean(col["penetration_depth_cm"]),
        "mean_intersection_volume_cm3": mean(col["intersection_volume_cm3"]),
        "mean_intersection_volume_1mm_cm3": mean(col["intersection_volume_1mm_cm3"]),
        "mean_simulation_displacement_cm": mean(col["simulation_displacement_cm"]),
        "std_simulation_displacement_cm": float(np.std(col["simulation_displacement_cm"])) if n else
        float("nan"),
        "three_plus_fingers_percent": 100 * mean(col["fingers_in_contact"] >= 3),
        "precision_percent": 100 * mean(np.isin(types, list(PRECISION))),
        # Worker time: each shard's build seconds, summed over shards (process-seconds).
        # (0 unless every shard recorded it: sidecars of older builds do not)
        "shard_seconds": (float(sum(s["seconds"] for s in sidecars))
                          if sidecars and all("seconds" in s for s in sidecars) else 0.0),
    }


def format_stats(s: dict) -> str:
    """Human-readable table of :func:`dataset_stats`."""
    lines = [
        f"grasps: {s['grasps']}  objects: {s['objects']} ({s['objects_with_grasps']} with grasps)",
        f"per split: {s['grasps_per_split']}",
        f"per category (objects): {s['categories']}",
        f"per category (grasps): {s['grasps_per_category']}",
        f"per grasp type: {s['grasps_per_type']}",
        "",
        "| figure | value | target |",
        "|---|---|---|",
        f"| contact | {s['contact_percent']:.1f} % | 100 % |",
        f"| mean penetration depth | {s['mean_penetration_depth_cm']:.3f} cm | <= 0.3 cm |",
        f"| mean intersection volume (0.5 cm voxels) | {s['mean_intersection_volume_cm3']:.2f} cm³ "
        "| <= 2 cm³ |",
        f"| mean intersection volume (1 mm voxels) | {s['mean_intersection_volume_1mm_cm3']:.2f} cm³ "
        "| – |",
        f"| mean simulation displacement | {s['mean_simulation_displacement_cm']:.2f} ± "
        f"{s['std_simulation_displacement_cm']:.2f} cm | <= 1.5 cm (ObMan GT 1.66) |",
        f"| >= 3 fingers in contact | {s['three_plus_fingers_percent']:.1f} % | >= 90 % |",
        f"| precision grasps | {s['precision_percent']:.1f} % | >= 25 % |",
    ]
    if s.get("shard_seconds", 0.0) > 0:
        lines += ["", f"worker time: {s['shard_seconds'] / 3600:.2f} process-hours, "
                      f"{s['grasps'] / s['shard_seconds']:.3f} grasps per process-second"]
    return "\n".join(lines)


NOTES_MARKER = "<!-- notes below this line are kept by `graspfield data card` -->"


def picture_grid(data: Path, path: Path, n: int = 12, seed: int = 0, size: int = 192) -> Path:
    """Render ``n`` random grasps of the dataset into one PNG grid."""
    from model.geometry.render import Camera, Renderer, RenderMesh, image_grid, save_png
    from model.hand import load_hand_model

    hand = load_hand_model()
    rng = np.random.default_rng(seed)
    sidecars = [s for s in iter_sidecars(data) if s["grasps"] > 0]
    picks = []
    for side in rng.permutation(len(sidecars))[:n]:
        s = sidecars[int(side)]
        with np.load(Path(data) / "shards" / f"{s['name']}.npz", allow_pickle=False) as z:
            k = int(rng.integers(len(z["grasp_type"])))
            picks.append({key: z[key][k] for key in ("global_orient", "hand_pose", "betas",
                                                       "transl", "object_index")})
    manifest_objects = json.loads((Path(data) / "manifest.json").read_text())["objects"]
    import torch

    images = []
    with Renderer() as renderer:
        for pk in picks:
            oid = manifest_objects[int(pk["object_index"])]["id"]
            with np.load(Path(data) / "objects" / f"{oid}.npz", allow_pickle=False) as z:
                ov, of = z["vertices"], z["faces"]
            t = {k: torch.as_tensor(pk[k][None], dtype=torch.float32)
                 for k in ("global_orient", "hand_pose", "betas", "transl")}
            hv = hand(**t).vertices[0].numpy()
            centre = 0.5 * (hv.mean(axis=0) + ov.mean(axis=0))
            eye = centre + np.array([0.35, -0.35, 0.3])
            cam = Camera.look_at(eye, centre, up=(0, 0, 1), fov_deg=40, width=size, height=size)
            res = renderer.render([RenderMesh(hv, hand.faces, (0.87, 0.68, 0.56, 1.0)),
                                   RenderMesh(ov, of, (0.35, 0.55, 0.85, 1.0))], cam)
            images.append(res.rgb)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_png(path, image_grid(images, cols=4))
    return path


def write_card(data: Path, out: Path, figure: Path, command: str = "") -> Path:
    """Write ``docs/DATASET.md`` for a built dataset."""
    s = dataset_stats(data)
    manifest = json.loads((Path(data) / "manifest.json").read_text())
    # Hand-written notes (measurements, history) below the marker survive a rewrite.
    notes = ""
    if Path(out).is_file():
        old = Path(out).read_text()
        if NOTES_MARKER in old:
            notes = old.split(NOTES_MARKER, 1)[1].strip()
    picture_grid(data, figure)
    rel = Path(figure).name
    text = f"""# Dataset card: synthetic ObMan-like grasps

Built by `{command or manifest['created_by']}` (format version {manifest['format_version']},
seed {manifest['seed']}, hand model `{manifest['hand_model']['name']}`
sha256 `{manifest['hand_model']['sha256'][:16]}…`). Layout: `docs/DATA_FORMAT.md`.

**Objects**: procedural, watertight meshes at real scale in ObMan-like
categories (`training/data/objects.py`), split 80/10/10 by object.
**Grasps**: GraspIt-like optimisation on the open hand
(`training/data/grasps.py`), accepted only if in contact, shallow and stable
in simulation (obman_train protocol, `model/metrics/simulation.py`).
Per grasp: {manifest['preset']['query_points']:,} SDF query points (95 % near the surfaces at
1.5 cm / 0.5 cm, 5 % uniform), surface points with normals, hand parameters,
{manifest['preset']['renders']} render(s) at {manifest['preset']['image_size']}²
with masks, depth and cameras.

## Counts

{format_stats(s)}

## Random grasps

![random grasps](figures/{rel})

{NOTES_MARKER}

{notes}
"""
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    return out
