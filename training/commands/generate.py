"""``graspfield generate``: grasps for one object file.

::

    graspfield generate mug.obj --num 8 --out out/mug
    graspfield generate cloud.npy --checkpoint run/best.safetensors --no-refine

Input: a mesh (``.obj .ply .stl .off .glb``: surface-sampled) or a point cloud (``.npy``
(N, 3), ``.xyz`` / ``.txt`` / ``.csv`` text, a vertex-only ``.ply``), metres, any frame.
Writes under OUT: ``grasp_KK_hand.ply`` / ``.obj`` (fitted, refined hand),
``grasp_KK_gf.ply`` (the field's hand surface), ``scene.glb`` (object + hands),
``grasps.json`` (parameters, joints, metrics before/after refinement, timings, model
info) and ``preview.png``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer

MESH_SUFFIXES = {".obj", ".ply", ".stl", ".off", ".glb", ".gltf"}
CLOUD_POINTS = 3000


def load_object(path: Path, units: str = "m", seed: int = 0
                ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
    """Object points (N, 3) metres and its mesh (if the file is one), caller's frame."""
    import trimesh

    from model.geometry.sampling import sample_surface
    from model.geometry.units import to_metres

    suffix = path.suffix.lower()
    if suffix == ".npy":
        return to_metres(np.load(path, allow_pickle=False).astype(np.float64), units), None
    if suffix in (".xyz", ".txt", ".csv"):
        pts = np.loadtxt(path, delimiter="," if suffix == ".csv" else None)[:, :3]
        return to_metres(pts.astype(np.float64), units), None
    if suffix not in MESH_SUFFIXES:
        raise typer.BadParameter(f"{path}: unsupported object file type {suffix!r}")
    loaded = trimesh.load(path, force="mesh", process=False)
    vertices = to_metres(np.asarray(loaded.vertices, np.float64), units)
    faces = np.asarray(getattr(loaded, "faces", np.zeros((0, 3))), np.int64)
    if len(faces) == 0:  # a point cloud stored as PLY
        return vertices, None
    points, _, _ = sample_surface(vertices, faces, CLOUD_POINTS, seed)
    return points, (vertices, faces)


def preview_png(path: Path, object_mesh: tuple[np.ndarray, np.ndarray] | None,
                cloud: np.ndarray, hands: list[tuple[np.ndarray, np.ndarray]]) -> None:
    """A grid of one rendered view per grasp (pybullet), or vertex splats without it."""
    from model.geometry.render import save_png

    images = []
    for hv, hf in hands[:8] or [(np.zeros((0, 3)), np.zeros((0, 3), int))]:
        both = np.concatenate([cloud, hv]) if len(hv) else cloud
        lo, hi = both.min(0), both.max(0)
        images.append(_render_one(object_mesh, cloud, hv, hf, 0.5 * (lo + hi),
                                  float(np.linalg.norm(hi - lo))))
    from model.geometry.render import image_grid

    save_png(path, image_grid(images, cols=min(4, len(images))))


def _render_one(object_mesh: Any, cloud: np.ndarray, hv: np.ndarray, hf: np.ndarray,
                centre: np.ndarray, extent: float, size: int = 256) -> np.ndarray:
    # 40° field of view: a distance of 1.6 scene diagonals frames everything
    eye = centre + 1.6 * max(extent, 0.05) * np.array([0.6, -0.6, 0.5])
    try:
        from model.geometry.render import Camera, RenderMesh, render_meshes

        meshes = []
        if object_mesh is not None:
            meshes.append(RenderMesh(object_mesh[0], object_mesh[1], (0.6, 0.7, 0.9, 1.0)))
        if len(hf):
            meshes.append(RenderMesh(hv, hf, (0.95, 0.75, 0.6, 1.0)))
        if meshes:
            camera = Camera.look_at(eye, centre, width=size, height=size,
                                     far=10.0 * max(extent, 0.1))
            return render_meshes(meshes, camera).rgb
    except ImportError:  # pybullet missing: fall back to a splat of the points
        pass
    from model.geometry.transforms import look_at

    img = np.full((size, size, 3), 255, np.uint8)
    t = look_at(eye, centre)
    for pts, colour in ((cloud, (90, 110, 200)), (hv, (220, 150, 110))):
        if len(pts) == 0:
            continue
        cam = pts @ t[:3, :3].T + t[:3, 3]
        uv = (cam[:, :2] / cam[:, 2:3] * size * 1.3 + size / 2).astype(int)
        ok = np.all((uv >= 0) & (uv < size), axis=1)
        img[uv[ok, 1], uv[ok, 0]] = colour
    return img


def _metrics(m: Any) -> dict[str, Any] | None:
    return None if m is None else m.as_dict()


def generate(
    object_file: Annotated[Path, typer.Argument(help="Mesh or point cloud file, metres.")],
    out: Annotated[Path, typer.Option(help="Output directory.")],
    num: Annotated[int, typer.Option(help="Number of grasps.")] = 8,
    checkpoint: Annotated[Path | None, typer.Option(help="GF checkpoint (.safetensors); "
                                                    "default: the bundled one.")] = None,
    seed: Annotated[int, typer.Option(help="Grasp k uses seed + k.")] = 0,
    refine: Annotated[bool, typer.Option(help="Refine against the object.")] = True,
    units: Annotated[str, typer.Option(help="Units of the input file (m, cm, mm).")] = "m",
    resolution: Annotated[int | None, typer.Option(
        help="Meshing grid points per axis (default: GeneratorConfig.resolution; "
             "the paper: 128).")] = None,
    threads: Annotated[int, typer.Option(help="torch threads.")] = 1,
    sampler: Annotated[str, typer.Option(
        help="auto (the checkpoint's grasp bank if it has one), bank or gaussian.")] = "auto",
    hold: Annotated[bool, typer.Option(
        help="Physics hold test (gravity -z in the file's frame): grasps the object falls "
             "out of are drawn again, at most 5 draws each.")] = True,
) -> None:
    """Generate grasps for OBJECT_FILE; writes meshes, parameters (JSON) and a PNG preview."""
    import torch
    import trimesh

    from model.pipeline.generator import Generator, GeneratorConfig, default_checkpoint

    torch.set_num_threads(threads)
    path = checkpoint or default_checkpoint()
    try:
        config = GeneratorConfig(sampler=sampler, hold_test=hold)
        if resolution is not None:
            config.resolution = resolution
        gen = Generator.from_checkpoint(path, config=config)
    except ValueError as exc:  # unknown sampler, or "bank" without one
        raise typer.BadParameter(f"{path}: {exc}") from exc
    points, object_mesh = load_object(object_file, units, seed)
    result = gen.generate(points, num, seed, refine=refine, object_mesh=object_mesh)
    out.mkdir(parents=True, exist_ok=True)
    scene = trimesh.Scene()
    if object_mesh is not None:
        scene.add_geometry(trimesh.Trimesh(*object_mesh, process=False), node_name="object")
    records = []
    for k, grasp in enumerate(result.grasps):
        hand = trimesh.Trimesh(grasp.hand.vertices, grasp.hand.faces, process=False)
        hand.export(out / f"grasp_{k:02d}_hand.ply")
        hand.export(out / f"grasp_{k:02d}_hand.obj")
        trimesh.Trimesh(grasp.gf_hand_vertices, grasp.gf_hand_faces, process=False).export(
            out / f"grasp_{k:02d}_gf.ply")
        scene.add_geometry(hand, node_name=f"hand_{k:02d}")
        records.append({"seed": grasp.seed, "params": grasp.hand.params.as_dict(),
                        "joints": np.asarray(grasp.hand.joints).tolist(),
                        "fit_error_m": grasp.hand.fit_error_m,
                        "metrics": _metrics(grasp.metrics),
                        "metrics_before_refine": _metrics(grasp.metrics_before_refine),
                        "hold_cm": grasp.hold_cm, "attempts": grasp.attempts})
    if len(scene.geometry):
        scene.export(out / "scene.glb")
    (out / "grasps.json").write_text(json.dumps({
        "object_file": str(object_file), "object_centre": result.object_centre.tolist(),
        "failed": result.failed, "timings": result.timings, "model": gen.info,
        "grasps": records}, indent=2, default=float))
    preview_png(out / "preview.png", object_mesh, points,
                [(g.hand.vertices, g.hand.faces) for g in result.grasps])
    t = result.timings
    typer.echo(f"{len(result.grasps)} grasps ({result.failed} failed) in {t['total']:.2f} s: "
               + ", ".join(f"{k} {v:.2f}" for k, v in t.items() if k not in ("total",
                                                                             "num_queries")))
    typer.echo(f"wrote {out}")
