"""Grasp-synthesis evaluation (the paper's Table 1 layout) and the meshing benchmark.

Columns: ``GT`` (the dataset's synthesised grasps), ``Baseline`` (the parameter-regressing
VAE), ``GF`` (field → mesh → fit, the paper's pipeline), ``GF + refinement`` and, when the
generator runs its hold test (``GeneratorConfig.hold_test``), ``GF + refinement + hold
test``: the generator runs twice per object, the GF columns without the test, the last
column with it (same seeds). Rows:
contact ratio (%), intersection volume (cm³, 0.5 cm voxels), intersection depth (cm),
simulation displacement mean ± std (cm, gravity −z), diversity (k-means entropy and
cluster size on object-frame keypoints) and time per grasp (s). All metrics are measured
against the *true* object mesh; the networks only see a point cloud sampled from it.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray

from model.geometry.frames import GF_SCALE
from model.geometry.sampling import sample_surface
from model.hand import PART_NAMES, HandModel
from model.metrics.solid import Solid as _Solid
from model.pipeline.results import GraspMetrics

COLUMNS = ("GT", "Baseline", "GF", "GF + refinement")
HOLD_COLUMN = "GF + refinement + hold test"
ROWS = ("contact ratio %", "intersection volume cm3", "intersection depth cm",
        "simulation displacement cm", "diversity entropy", "diversity cluster size cm",
        "time per grasp s")
CLOUD_POINTS = 3000
DIVERSITY_CLUSTERS = 20  # HALO's k-means k (at most a quarter of the grasps measured)


def grasp_metrics(hand_vertices: ArrayLike, hand_faces: ArrayLike, vertex_parts: ArrayLike,
                  object_vertices: ArrayLike, object_faces: ArrayLike,
                  depth_samples: int = 2000, object_solid: _Solid | None = None) -> GraspMetrics:
    """Contact, penetration depth and intersection volume of one hand against one object.

    Parameters
    ----------
    hand_vertices : (V, 3) metres
    hand_faces : (F, 3) int
    vertex_parts : (V,) int, 0 palm .. 5 little
    object_vertices : (n, 3) metres, same frame
    object_faces : (m, 3) int
    depth_samples : hand surface samples added to the vertices for the depth
    object_solid : the object mesh prepared once (:class:`model.metrics.solid.Solid` of the
        same vertices and faces) when many hands are measured against one object
    """
    from model.metrics.contact import contact_report
    from model.metrics.intersection import intersection_volume_cm3, penetration_depth_cm

    solid = object_solid if object_solid is not None else _Solid(object_vertices, object_faces)
    report = contact_report(hand_vertices, hand_faces, vertex_parts, object_vertices, object_faces,
                            object_solid=solid)
    depth = penetration_depth_cm(hand_vertices, hand_faces, object_vertices, object_faces,
                                 n_samples=depth_samples, object_solid=solid)
    volume = intersection_volume_cm3(hand_vertices, hand_faces, object_vertices, object_faces,
                                     object_solid=solid)
    return GraspMetrics(in_contact=report.in_contact,
                        per_finger={k: bool(report.per_part.get(k, False)) for k in PART_NAMES},
                        fingers_in_contact=report.fingers_in_contact,
                        penetration_depth_cm=float(depth), intersection_volume_cm3=float(volume))


@dataclass
class EvalObject:
    """One object to evaluate on: mesh in metres (object frame) and optional GT hands."""

    object_id: str
    vertices: NDArray[np.float64]
    faces: NDArray[np.int64]
    gt_params: list[dict[str, NDArray[np.float32]]] = field(default_factory=list)


@dataclass
class _Column:
    contact: list[bool] = field(default_factory=list)
    volume: list[float] = field(default_factory=list)
    depth: list[float] = field(default_factory=list)
    simulation: list[float] = field(default_factory=list)
    keypoints: list[NDArray[np.float64]] = field(default_factory=list)
    seconds: list[float] = field(default_factory=list)

    def add(self, metrics: GraspMetrics, joints: NDArray[np.float64], centre: NDArray,
            simulation: float | None) -> None:
        self.contact.append(metrics.in_contact)
        self.volume.append(metrics.intersection_volume_cm3)
        self.depth.append(metrics.penetration_depth_cm)
        if simulation is not None:
            self.simulation.append(simulation)
        self.keypoints.append(np.asarray(joints) - centre)

    def summary(self, seed: int) -> dict[str, Any]:
        from model.metrics.diversity import grasp_diversity

        n = len(self.contact)
        if n == 0:
            return dict.fromkeys(ROWS) | {"count": 0}
        out: dict[str, Any] = {
            "count": n,
            "contact ratio %": 100.0 * float(np.mean(self.contact)),
            "intersection volume cm3": float(np.mean(self.volume)),
            "intersection depth cm": float(np.mean(self.depth)),
            "simulation displacement cm": (
                {"mean": float(np.mean(self.simulation)), "std": float(np.std(self.simulation))}
                if self.simulation else None),
            "time per grasp s": float(np.mean(self.seconds)) if self.seconds else None,
        }
        # HALO's 20 clusters, fewer for small samples: with k = n every cluster is a
        # singleton (size 0, entropy log n whatever the grasps); k = n/4 leaves ~4 per cluster.
        clusters = min(DIVERSITY_CLUSTERS, n // 4)
        out["diversity clusters"] = clusters
        if clusters >= 2:
            div = grasp_diversity(np.stack(self.keypoints), n_clusters=clusters, seed=seed)
            out["diversity entropy"] = float(div.entropy)
            out["diversity cluster size cm"] = float(div.mean_cluster_size_cm)
        else:
            out["diversity entropy"] = out["diversity cluster size cm"] = None
        return out


def _simulate(hand_v: NDArray, hand_f: NDArray, obj: EvalObject) -> float:
    from model.metrics.simulation import simulation_displacement_cm

    return float(simulation_displacement_cm(hand_v, hand_f, obj.vertices, obj.faces,
                                            gravity=(0.0, 0.0, -9.8)).displacement_cm)


def _hand_from_params(hand: HandModel, params: dict[str, ArrayLike]) -> tuple[NDArray, NDArray]:
    with torch.no_grad():
        out = hand(**{k: torch.tensor(np.asarray(params[k], np.float32)).reshape(1, -1)
                      for k in ("global_orient", "hand_pose", "betas", "transl")})
    return out.vertices[0].numpy().astype(np.float64), out.joints[0].numpy().astype(np.float64)


def evaluate_grasp_synthesis(generator: Any, objects: Sequence[EvalObject],
                             samples_per_object: int = 5, seed: int = 0,
                             baseline: torch.nn.Module | None = None, simulate: bool = True,
                             progress: Any = None) -> dict[str, Any]:
    """Fill the Table-1 columns on ``objects``.

    Parameters
    ----------
    generator : model.pipeline.generator.Generator
    objects : EvalObject list (meshes in metres; GT hands, if any, as parameters)
    samples_per_object : grasps drawn per object for the networks
    seed : base seed (object ``i`` uses ``seed + 1000 i``)
    baseline : BaselineVAE, optional (column left empty without it)
    simulate : run the pybullet stability test (slowest metric)
    progress : callable(str), optional, called once per object

    Returns
    -------
    dict
        ``columns``, ``rows``, ``table`` (column -> row -> value), ``objects`` (count),
        ``failed`` (draws with no hand surface), ``timings`` (mean seconds per stage),
        ``grasps`` (one record per GF and GF + refinement grasp: object, seed, column,
        simulation displacement and the grasp metrics).
    """
    hand = generator.hand
    faces = np.asarray(hand.faces)
    parts = np.asarray(hand.vertex_parts)
    hold = bool(getattr(generator.config, "hold_test", False)) \
        and int(getattr(generator.config, "hold_attempts", 1)) > 1
    columns = COLUMNS + ((HOLD_COLUMN,) if hold else ())
    cols = {c: _Column() for c in columns}
    failed = 0
    stage_times: dict[str, list[float]] = {}
    per_grasp: list[dict[str, Any]] = []
    for i, obj in enumerate(objects):
        obj_seed = seed + 1000 * i
        cloud, _, _ = sample_surface(obj.vertices, obj.faces, CLOUD_POINTS, obj_seed)
        centre = cloud.mean(0)
        solid = _Solid(obj.vertices, obj.faces)
        for params in obj.gt_params:
            hv, hj = _hand_from_params(hand, params)
            m = grasp_metrics(hv, faces, parts, obj.vertices, obj.faces, object_solid=solid)
            cols["GT"].add(m, hj, centre, _simulate(hv, faces, obj) if simulate else None)
        if baseline is not None:
            for k in range(samples_per_object):
                t = time.perf_counter()
                hv, hj = sample_baseline(baseline, hand, cloud, generator.num_object_points,
                                         obj_seed + k)
                cols["Baseline"].seconds.append(time.perf_counter() - t)
                m = grasp_metrics(hv, faces, parts, obj.vertices, obj.faces, object_solid=solid)
                cols["Baseline"].add(m, hj, centre, _simulate(hv, faces, obj) if simulate else None)
        run = generator.run(cloud, samples_per_object, obj_seed, refine=True,
                            object_mesh=(obj.vertices, obj.faces), hold_test=False)
        res = run.result
        failed += res.failed
        for stage, value in res.timings.items():
            stage_times.setdefault(stage, []).append(value)
        n = max(len(res.grasps), 1)
        total = res.timings["total"] - res.timings.get("metrics", 0.0)
        without_refine = total - res.timings.get("refine", 0.0)
        if hold:
            held = generator.run(cloud, samples_per_object, obj_seed, refine=True,
                                 object_mesh=(obj.vertices, obj.faces), hold_test=True).result
            for stage, value in held.timings.items():
                stage_times.setdefault(f"hold test: {stage}", []).append(value)
            held_total = held.timings["total"] - held.timings.get("metrics", 0.0)
            for grasp in held.grasps:
                if grasp.metrics is None:
                    continue
                sim = _simulate(grasp.hand.vertices, faces, obj) if simulate else None
                cols[HOLD_COLUMN].add(grasp.metrics, grasp.hand.joints, centre, sim)
                cols[HOLD_COLUMN].seconds.append(held_total / max(len(held.grasps), 1))
                per_grasp.append({"object": obj.object_id, "seed": grasp.seed,
                                  "column": HOLD_COLUMN, "simulation_cm": sim,
                                  "hold_cm": grasp.hold_cm, "attempts": grasp.attempts,
                                  **grasp.metrics.as_dict()})
        for g, grasp in enumerate(res.grasps):
            before = grasp.metrics_before_refine
            after = grasp.metrics
            if before is None or after is None:
                continue
            fv = run.fitted_vertices[g]
            sims = [_simulate(v, faces, obj) if simulate else None
                    for v in (fv, grasp.hand.vertices)]
            cols["GF"].add(before, run.fitted_joints[g], centre, sims[0])
            cols["GF"].seconds.append(without_refine / n)
            cols["GF + refinement"].add(after, grasp.hand.joints, centre, sims[1])
            cols["GF + refinement"].seconds.append(total / n)
            for column, m, sim in (("GF", before, sims[0]), ("GF + refinement", after, sims[1])):
                per_grasp.append({"object": obj.object_id, "seed": grasp.seed,
                                  "column": column, "simulation_cm": sim, **m.as_dict()})
        if progress is not None:
            progress(f"{obj.object_id}: {len(res.grasps)} grasps, {res.failed} failed, "
                     f"{res.timings['total']:.1f} s")
    table = {c: cols[c].summary(seed) for c in columns}
    return {"columns": list(columns), "rows": list(ROWS), "table": table,
            "objects": len(objects), "samples_per_object": samples_per_object,
            "failed": failed,
            "timings": {k: float(np.mean(v)) for k, v in stage_times.items()},
            "grasps": per_grasp}


def sample_baseline(baseline: torch.nn.Module, hand: HandModel, cloud_m: ArrayLike,
                    num_points: int, seed: int) -> tuple[NDArray, NDArray]:
    """One baseline grasp for a cloud (caller frame, metres): hand vertices and joints."""
    pts = np.asarray(cloud_m, np.float64)
    centre = pts.mean(0)
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(pts), num_points, replace=len(pts) < num_points)
    enc = torch.as_tensor((pts[idx] - centre) * GF_SCALE, dtype=torch.float32)[None]
    with torch.no_grad():
        code = baseline.encode_object(enc)
        params = baseline.decode(baseline.sample_latent(code, 1, seed))
        out = hand(params["global_orient"], params["hand_pose"], params["betas"],
                   params["transl"])
    return (out.vertices[0].numpy().astype(np.float64) + centre,
            out.joints[0].numpy().astype(np.float64) + centre)


# ---------------------------------------------------------------------- datasets
def dataset_objects(root: str | Path, split: str = "test", max_objects: int | None = None,
                    gt_per_object: int | None = None) -> list[EvalObject]:
    """Objects of a dataset split (docs/DATA_FORMAT.md) with their stored grasps as GT.

    ``max_objects`` picks that many evenly spaced over the split's objects (they are stored
    category by category, so the first ones would be the first categories only)."""
    from training.dataset import dataset_object_ids, evenly_spaced, read_shard, shard_paths

    root = Path(root)
    ids = dataset_object_ids(root)
    gt: dict[int, list[dict[str, NDArray[np.float32]]]] = {}
    keys = ("global_orient", "hand_pose", "betas", "transl", "object_index")
    for path in shard_paths(root, split):
        arrays = read_shard(path, keys)
        for g, index in enumerate(np.asarray(arrays["object_index"])):
            gt.setdefault(int(index), []).append(
                {k: np.asarray(arrays[k][g], np.float32) for k in keys[:4]})
    objects = []
    for index in evenly_spaced(sorted(gt), max_objects):
        with np.load(root / "objects" / f"{ids[index]}.npz", allow_pickle=False) as data:
            vertices, faces = np.asarray(data["vertices"], np.float64), np.asarray(data["faces"])
        grasps = gt[index] if gt_per_object is None else gt[index][:gt_per_object]
        objects.append(EvalObject(ids[index], vertices, faces.astype(np.int64), grasps))
    return objects


def folder_objects(path: str | Path, max_objects: int | None = None) -> list[EvalObject]:
    """Any folder of meshes (``training.data.importer.import_folder``), no GT."""
    from training.data.importer import import_folder

    result = import_folder(path)
    objs = [EvalObject(o.object_id, np.asarray(o.vertices, np.float64),
                       np.asarray(o.faces, np.int64)) for o in result.accepted]
    return objs[:max_objects] if max_objects is not None else objs


# ---------------------------------------------------------------------- tables
def _cell(value: Any) -> str:
    if value is None:
        return "–"
    if isinstance(value, dict):
        return f"{value['mean']:.2f} ± {value['std']:.2f}"
    if isinstance(value, float) and not math.isfinite(value):
        return "–"
    return f"{value:.2f}" if isinstance(value, float) else str(value)


def markdown_table(report: dict[str, Any], paper: bool = True) -> str:
    """The report as a Markdown table (its columns: GT, Baseline, GF, GF + refinement, and
    GF + refinement + hold test when the generator ran its hold test)."""
    cols = report["columns"]
    lines = ["| grasp synthesis | " + " | ".join(cols) + " |",
             "|---|" + "---|" * len(cols)]
    for row in report["rows"]:
        lines.append(f"| {row} | " + " | ".join(_cell(report["table"][c].get(row)) for c in cols)
                     + " |")
    lines.append("| grasps | " + " | ".join(str(report["table"][c].get("count", 0)) for c in cols)
                 + " |")
    lines.append("| diversity k-means k | "
                 + " | ".join(str(report["table"][c].get("diversity clusters", "–")) for c in cols)
                 + " |")
    if paper:
        lines += ["", "Paper (ObMan test objects): Baseline 66.89 % / 14.46 cm³ / 0.94 cm / "
                  "4.56 cm; GF 89.4 % / 6.05 cm³ / 0.56 cm / 2.07 cm; GT displacement 1.66 cm."]
    return "\n".join(lines) + "\n"


def save_report(report: dict[str, Any], out: str | Path, stem: str = "eval") -> tuple[Path, Path]:
    """Write ``stem.json`` and ``stem.md`` under ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    json_path, md_path = out / f"{stem}.json", out / f"{stem}.md"
    json_path.write_text(json.dumps(report, indent=2, default=float))
    md_path.write_text(markdown_table(report))
    return json_path, md_path


# ---------------------------------------------------------------------- bench
def benchmark_meshing(generator: Any, clouds: Iterable[ArrayLike], num_grasps: int = 1,
                      seed: int = 0, resolution: int = 128,
                      ours_resolutions: Sequence[int] | None = None) -> dict[str, Any]:
    """The paper's dense two-stage meshing vs ours on the same latents.

    Dense (the paper): fp32, two ``resolution``³ grids, the first over the scene box
    [-1, 1]³, each point decoded by the network's own forward pass (the latent
    concatenated to every query point, as the paper's DeepSDF-style code evaluates it).
    The same grids are also timed with our per-latent evaluator (the latent's share of the
    first and skip layers computed once: :class:`~model.pipeline.field.LatentField`), which
    gives the same values (to ~1e-8) and isolates the meshing's own gain. Ours: the
    generator's meshing (adaptive, its precision), in the box around the object
    (hand-frame fields: the box the latent's wrist frame puts the hand in), with a second
    stage of each of ``ours_resolutions`` grid points per axis (default: ``resolution``).

    Returns ``rows`` (one per latent and resolution of ours) and ``ours``, one summary per
    resolution: queries and seconds of both, ``query_ratio``, ``speedup`` (against the
    paper's evaluation), ``speedup_same_evaluator`` and the Chamfer (cm², mean and max)
    between the dense mesh and ours (metres). The first resolution's summary is repeated at
    the top level.
    """
    from model.metrics.reconstruction import chamfer_distance_cm2
    from model.pipeline.field import (
        LatentField,
        extract_hand_mesh,
        hand_frame_bounds,
        int8_available,
    )

    resolutions = [int(r) for r in (ours_resolutions or [resolution])]
    if any(r < 2 for r in resolutions) or resolution < 2:
        raise ValueError(f"resolutions must be at least 2, got {resolution} and {resolutions}")
    rows = []
    cfg = generator.config
    scene = (np.full(3, -1.0), np.full(3, 1.0))
    level = float(cfg.hand_level_m) * GF_SCALE
    for i, cloud in enumerate(clouds):
        _, centred, enc = generator.prepare_object(cloud, seed + i)
        with torch.no_grad():
            code = generator.net.encode_object(enc)
        for k in range(num_grasps):
            with torch.no_grad():
                latent = generator.net.sample_latent(code, 1, seed + i * 1000 + k)[0]
            dense = {}
            for name, fast in (("paper", False), ("evaluator", True)):
                lf = LatentField(generator.net, latent, cfg.chunk_size, bf16=False, fast=fast)
                dense[name] = extract_hand_mesh(lf, scene, mode="dense", resolution=resolution,
                                                level=level)
            dense_m = dense["paper"].vertices / GF_SCALE
            box = hand_frame_bounds(generator.net, latent, _bounds(centred))
            for res in resolutions:
                ours = generator.decode_grasp(latent, box, 0, "adaptive", resolution=res)
                chamfer = (chamfer_distance_cm2(dense_m, ours.vertices_m)
                           if len(dense_m) and len(ours.vertices_m) else float("nan"))
                rows.append({"object": i, "grasp": k, "resolution": res,
                             "dense_queries": dense["paper"].num_queries,
                             "adaptive_queries": ours.num_queries,
                             "dense_s": dense["paper"].timings["total"],
                             "dense_evaluator_s": dense["evaluator"].timings["total"],
                             "adaptive_s": ours.mesh_seconds, "chamfer_cm2": chamfer})
    summaries = []
    for res in resolutions:
        sel = [r for r in rows if r["resolution"] == res]
        dq = sum(r["dense_queries"] for r in sel)
        aq = sum(r["adaptive_queries"] for r in sel)
        ds = sum(r["dense_s"] for r in sel)
        de = sum(r["dense_evaluator_s"] for r in sel)
        as_ = sum(r["adaptive_s"] for r in sel)
        chamfers = [r["chamfer_cm2"] for r in sel if math.isfinite(r["chamfer_cm2"])]
        summaries.append({
            "adaptive_resolution": res, "dense_queries": dq, "adaptive_queries": aq,
            "query_ratio": dq / max(aq, 1), "dense_s": ds, "dense_evaluator_s": de,
            "adaptive_s": as_, "speedup": ds / max(as_, 1e-9),
            "speedup_same_evaluator": de / max(as_, 1e-9),
            "chamfer_cm2_mean": float(np.mean(chamfers)) if chamfers else None,
            "chamfer_cm2_max": float(np.max(chamfers)) if chamfers else None})
    return {"rows": rows, "dense_resolution": int(resolution), "bf16": bool(cfg.bf16),
            "int8": bool(getattr(cfg, "int8", False)) and not cfg.bf16 and int8_available(),
            "ours": summaries, **summaries[0]}


def _bounds(centred_m: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
    from model.pipeline.field import meshing_bounds

    return meshing_bounds(centred_m * GF_SCALE)
