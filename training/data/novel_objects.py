"""Objects from outside the procedural categories, for "unseen object" evaluation.

None of these shapes belongs to ``objects.CATEGORIES``: rings, bent fruit,
tools with holes, a teapot, a dumbbell, a pear, a rock. ``write_novel_objects``
writes them to disk in a mix of formats (OBJ, PLY, STL, OFF, GLB with a node
transform) plus one URDF that references a mesh with a ``scale`` and a
rotated ``<origin>``, so that evaluation goes through ``importer.import_folder``
end to end, exactly as a user's own objects would.

Conventions as in ``objects``: metres, +z up, centred on the area-weighted
surface centroid, watertight single component, 500-5,000 faces.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import manifold3d as mf
import numpy as np
import trimesh

from training.data.objects import (
    MAX_FACES,
    ObjectMesh,
    _capsule,
    _cross_section,
    _cylinder_z,
    _mirror_profile,
    _Params,
    _revolve,
    _round,
    _seeded_rng,
    _torus,
    manifold_to_object,
)

__all__ = [
    "NOVEL_GENUS",
    "NOVEL_SHAPES",
    "URDF_MESH_SCALE",
    "make_novel_object",
    "make_novel_objects",
    "write_novel_objects",
]

NOVEL_SHAPES: tuple[str, ...] = (
    "torus",
    "banana",
    "wrench",
    "teapot",
    "dumbbell",
    "pear",
    "rock",
)
NOVEL_GENUS: dict[str, int] = {"torus": 1, "wrench": 1, "teapot": 1}
"""Genus of the shapes with through-holes (others have genus 0)."""

URDF_MESH_SCALE = 0.5
"""The URDF's mesh file is written at ``1 / URDF_MESH_SCALE`` size; the URDF scales it back."""

_SEG = 40


def _tube_along(points: np.ndarray, radii: np.ndarray, segments: int) -> mf.Manifold:
    """Union of sphere-swept segments through ``points`` (mm) with varying ``radii``."""
    pieces = []
    for i in range(len(points) - 1):
        a = mf.Manifold.sphere(float(radii[i]), segments).translate(tuple(points[i]))
        b = mf.Manifold.sphere(float(radii[i + 1]), segments).translate(tuple(points[i + 1]))
        pieces.append(mf.Manifold.batch_hull([a, b]))
    return mf.Manifold.batch_boolean(pieces, mf.OpType.Add)


def _torus_shape(p: _Params) -> mf.Manifold:
    major = p.mm("major_radius", 22.0, 45.0)
    minor = p.mm("minor_radius", 5.0, min(13.0, major * 0.45))
    squash = p.ratio("z_scale", 0.7, 1.0)
    ring = _torus(major, minor, 48).scale((1.0, 1.0, squash))
    return ring.rotate((float(p.ratio("tilt_deg", 0.0, 20.0)), 0.0, 0.0))


def _banana(p: _Params) -> mf.Manifold:
    bend = p.mm("bend_radius", 70.0, 130.0)
    span = np.radians(p.ratio("arc_deg", 60.0, 100.0))
    r_max = p.mm("max_radius", 11.0, 18.0)
    angles = np.linspace(-span / 2, span / 2, 11)
    points = np.c_[bend * np.sin(angles), np.zeros_like(angles), bend * (1 - np.cos(angles))]
    t = np.linspace(-1.0, 1.0, len(angles))
    radii = r_max * (0.35 + 0.65 * np.sqrt(np.clip(1 - t**2, 0, 1)))
    body = _tube_along(points, radii, 20)
    tip = points[-1] + np.array([0.3 * radii[-1], 0.0, 1.5 * radii[-1]])
    stem = _capsule(tuple(points[-1]), tuple(tip), 0.45 * radii[-1] + 1.0, 12)
    return body + stem


def _wrench(p: _Params) -> mf.Manifold:
    length = p.mm("length", 100.0, 180.0)
    width = p.mm("handle_width", 10.0, 18.0)
    thick = p.mm("thickness", 5.0, 8.0)
    head_r = p.mm("head_radius", 14.0, 22.0)
    jaw = p.mm("jaw_width", 8.0, min(16.0, head_r))
    ring_r = p.mm("ring_radius", 10.0, 16.0)
    hole_r = p.set_mm("ring_hole_radius", ring_r * p.ratio("ring_hole_ratio", 0.45, 0.6))
    angle = p.ratio("jaw_angle_deg", 0.0, 25.0)
    handle = _cross_section(
        [[0.0, -width / 2], [length, -width / 2], [length, width / 2], [0.0, width / 2]]
    )
    head = mf.CrossSection.circle(head_r, 40)
    slot = (
        _cross_section([[0, -jaw / 2], [3 * head_r, -jaw / 2], [3 * head_r, jaw / 2], [0, jaw / 2]])
        .rotate(180.0 + angle)
        .translate((-head_r * 0.15, 0.0))
    )
    ring = mf.CrossSection.circle(ring_r, 40).translate((length, 0.0))
    hole = mf.CrossSection.circle(hole_r, 6).translate((length, 0.0))  # hexagonal socket
    outline = _round(handle + head + ring, concave=3.0) - slot - hole
    return mf.Manifold.extrude(outline, thick).translate((0.0, 0.0, -thick / 2))


def _teapot(p: _Params) -> mf.Manifold:
    radius = p.mm("body_radius", 42.0, 62.0)
    height = p.set_mm("body_height", radius * p.ratio("body_aspect", 1.1, 1.6))
    theta = np.linspace(-np.pi / 2, np.pi / 2, 17)
    base = 0.6 * radius
    r = radius * np.cos(theta)
    z = height / 2 * (1 + np.sin(theta))
    r = np.maximum(r, np.where(theta < 0, base, 0.0))
    right = np.vstack([[[0.0, 0.0]], np.c_[r, z][1:-1], [[0.0, height]]])
    body = _round(_mirror_profile(right), convex=2.0)
    knob_r = p.mm("knob_radius", 5.0, 9.0)
    spout_len = p.mm("spout_length", 35.0, 55.0)
    tube = p.mm("handle_tube_radius", 4.5, 7.0)
    major = p.mm("handle_major_radius", 18.0, 0.45 * height)

    solid = _revolve(body, 48)
    knob = mf.Manifold.sphere(knob_r, 20).translate((0.0, 0.0, height + knob_r * 0.6))
    t = np.linspace(0.0, 1.0, 6)
    spout_pts = np.c_[
        radius * 0.7 + spout_len * t, np.zeros_like(t), height * 0.35 + spout_len * 0.9 * t**1.5
    ]
    spout = _tube_along(spout_pts, np.linspace(0.22 * radius, 6.0, len(t)), 16)
    # torus segment: only the part outside the body remains visible
    handle = _torus(major, tube, 40).rotate((90.0, 0.0, 0.0))
    handle = handle.translate((-radius, 0.0, height * 0.5))
    return mf.Manifold.batch_boolean([solid, knob, spout, handle], mf.OpType.Add)


def _dumbbell(p: _Params) -> mf.Manifold:
    bar_r = p.mm("bar_radius", 10.0, 15.0)
    bar_l = p.mm("bar_length", 70.0, 110.0)
    plate_r = p.mm("weight_radius", 24.0, 42.0)
    plate_r_ball = min(plate_r, 36.0)  # keeps ball dumbbells under 24 cm
    plate_w = p.mm("weight_width", 18.0, 35.0)
    style = p.choice("weight_style", ("disc", "hex", "ball"))
    x = bar_l / 2
    bar = _cylinder_z(bar_r, -x - 2, x + 2, 32).rotate((0.0, 90.0, 0.0))
    parts = [bar]
    for sign in (-1.0, 1.0):
        if style == "ball":
            weight = mf.Manifold.sphere(plate_r_ball, 40)
            centre = sign * (x + plate_r_ball * 0.8)
        else:
            segments = 6 if style == "hex" else 48
            weight = mf.Manifold.cylinder(plate_w, plate_r, plate_r, segments, True)
            weight = weight.rotate((0.0, 90.0, 0.0))
            centre = sign * (x + plate_w / 2)
        parts.append(weight.translate((centre, 0.0, 0.0)))
    return mf.Manifold.batch_boolean(parts, mf.OpType.Add)


def _pear(p: _Params) -> mf.Manifold:
    r_low = p.mm("bottom_radius", 28.0, 42.0)
    r_top = p.set_mm("top_radius", r_low * p.ratio("top_ratio", 0.45, 0.7))
    gap = p.set_mm("centre_distance", r_low * p.ratio("neck_ratio", 0.9, 1.3))
    low = mf.CrossSection.circle(r_low, 48).translate((0.0, r_low))
    top = mf.CrossSection.circle(r_top, 40).translate((0.0, r_low + gap))
    neck = mf.CrossSection.batch_hull([low, top])
    section = _round(low + top + neck, concave=r_top)
    fruit = _revolve(section, 40)
    z_top = r_low + gap + r_top
    stem = _capsule((0.0, 0.0, z_top - 4.0), (2.0, 0.0, z_top + 10.0), 1.8, 10)
    return fruit + stem


def _rock(p: _Params) -> mf.Manifold:
    size = p.mm("size", 30.0, 70.0)
    n_points = p.integer("n_corners", 4, 9)
    corner_r = p.mm("corner_radius", 2.0, 6.0)
    directions = p.rng.normal(size=(n_points, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    radii = size * p.rng.uniform(0.6, 1.0, size=n_points)
    corners = directions * radii[:, None]
    # a tetrahedron-ish core keeps every rock three-dimensional
    tetra = size * 0.45 * np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float)
    balls = [
        mf.Manifold.sphere(corner_r, 16).translate(tuple(c)) for c in np.vstack([corners, tetra])
    ]
    return mf.Manifold.batch_hull(balls)


_NOVEL_BUILDERS: dict[str, Callable[[_Params], mf.Manifold]] = {
    "torus": _torus_shape,
    "banana": _banana,
    "wrench": _wrench,
    "teapot": _teapot,
    "dumbbell": _dumbbell,
    "pear": _pear,
    "rock": _rock,
}


def make_novel_object(name: str, seed: int = 0) -> ObjectMesh:
    """Build one novel object (see ``NOVEL_SHAPES``); deterministic in ``seed``.

    Returns
    -------
    ObjectMesh
        ``category="novel"``, ``params["shape"] = name``, metres, centred.
    """
    if name not in _NOVEL_BUILDERS:
        raise ValueError(f"unknown novel shape {name!r}; expected one of {NOVEL_SHAPES}")
    sampler = _Params(_seeded_rng(f"novel/{name}", seed))
    solid = _NOVEL_BUILDERS[name](sampler)
    tolerance = 0.02
    while solid.num_tri() > MAX_FACES:
        solid = solid.simplify(tolerance)
        tolerance *= 2.0
    params = {"shape": name, **sampler.values}
    return manifold_to_object(
        solid, "novel", params, f"novel-{name}-{seed}", genus=NOVEL_GENUS.get(name, 0)
    )


def make_novel_objects(seed: int = 0) -> list[ObjectMesh]:
    """One object of each ``NOVEL_SHAPES`` entry."""
    return [make_novel_object(name, seed) for name in NOVEL_SHAPES]


_FORMATS = {
    "torus": "obj",
    "banana": "ply",
    "wrench": "stl",
    "teapot": "glb",
    "dumbbell": "off",
    "pear": "obj",
}
_URDF_SHAPE = "rock"
_URDF_RPY = (np.pi / 2, 0.0, 0.0)


def write_novel_objects(out_dir: str | Path, seed: int = 0) -> list[Path]:
    """Write the novel objects as files for ``importer.import_folder``.

    Layout::

        out_dir/torus.obj  banana.ply  wrench.stl  teapot.glb  dumbbell.off  pear.obj
        out_dir/rock.urdf              # <mesh filename="meshes/rock.stl" scale="0.5 0.5 0.5">
        out_dir/meshes/rock.stl        # written at 2x size, rotated by -90 deg about x
        out_dir/novel_objects.json     # shape name -> file, params

    ``teapot.glb`` stores the mesh rotated and puts the inverse rotation on its
    scene node, so loading it must apply node transforms. The URDF's mesh is
    written at ``1 / URDF_MESH_SCALE`` size and pre-rotated, so the URDF's
    ``scale`` and ``<origin rpy>`` must both be applied to recover the object.
    After import every file gives the object of ``make_novel_object(name,
    seed)`` up to the centring translation.

    Parameters
    ----------
    out_dir : str or Path
        Created if missing.
    seed : int
        Shape seed.

    Returns
    -------
    list of Path
        Every file written (mesh files, the URDF and its mesh, the manifest).
    """
    out = Path(out_dir)
    (out / "meshes").mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    manifest: dict[str, dict] = {}
    for obj in make_novel_objects(seed):
        name = obj.params["shape"]
        vertices = obj.vertices.astype(np.float64)
        if name == _URDF_SHAPE:
            rotation = trimesh.transformations.euler_matrix(*_URDF_RPY, axes="sxyz")
            stored = vertices @ rotation[:3, :3]  # inverse rotation (R^T applied per row)
            path = out / "meshes" / f"{name}.stl"
            trimesh.Trimesh(stored / URDF_MESH_SCALE, obj.faces, process=False).export(path)
            written.append(path)
            urdf = out / f"{name}.urdf"
            urdf.write_text(_urdf_text(name, f"meshes/{name}.stl"))
            written.append(urdf)
            manifest[name] = {"file": urdf.name, "params": obj.params}
            continue
        fmt = _FORMATS[name]
        path = out / f"{name}.{fmt}"
        if fmt == "glb":
            node = trimesh.transformations.rotation_matrix(np.pi / 3, [0.0, 1.0, 0.0])
            node[:3, 3] = [0.05, -0.02, 0.01]
            stored = (vertices - node[:3, 3]) @ node[:3, :3]
            scene = trimesh.Scene()
            scene.add_geometry(trimesh.Trimesh(stored, obj.faces, process=False), transform=node)
            scene.export(path)
        else:
            trimesh.Trimesh(vertices, obj.faces, process=False).export(path)
        written.append(path)
        manifest[name] = {"file": path.name, "params": obj.params}
    manifest_path = out / "novel_objects.json"
    manifest_path.write_text(json.dumps({"seed": seed, "objects": manifest}, indent=2))
    written.append(manifest_path)
    return written


def _urdf_text(name: str, mesh_file: str) -> str:
    s = URDF_MESH_SCALE
    rpy = " ".join(f"{a:.10f}" for a in _URDF_RPY)
    return f"""<?xml version="1.0"?>
<robot name="{name}">
  <link name="base_link">
    <inertial>
      <mass value="0.2"/>
      <inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/>
    </inertial>
    <visual>
      <origin xyz="0.01 0 0" rpy="{rpy}"/>
      <geometry><mesh filename="{mesh_file}" scale="{s} {s} {s}"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.01 0 0" rpy="{rpy}"/>
      <geometry><mesh filename="{mesh_file}" scale="{s} {s} {s}"/></geometry>
    </collision>
  </link>
</robot>
"""
