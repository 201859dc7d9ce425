"""Write a folder of meshes from outside the synthetic categories, for
``graspfield eval --objects DIR`` (generalisation to unseen shapes).

The shapes are trimesh primitives and their combinations — a torus (ring), a
cone (funnel), a capsule (pill), a dumbbell, a pear-like blend of spheres, a
triangular prism (wedge), a tetrahedral "toy" and an L-shaped bracket — none of
which the procedural generator (`training/data/objects.py`) makes. Sizes are
everyday (6–18 cm). Deterministic.

    python scripts/make_outside_objects.py --out /tmp/outside_objects
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import trimesh


def _manifold(solid) -> trimesh.Trimesh:
    """A manifold3d solid as a trimesh mesh."""
    mesh = solid.to_mesh()
    return trimesh.Trimesh(mesh.vert_properties[:, :3], mesh.tri_verts, process=True)


def outside_objects() -> dict[str, trimesh.Trimesh]:
    """Name -> watertight mesh, metres, centred at the origin."""
    import manifold3d as m3

    c = trimesh.creation
    sphere = m3.Manifold.sphere
    shapes = {
        "torus_ring": c.torus(major_radius=0.045, minor_radius=0.015, major_sections=48,
                              minor_sections=24),
        "cone_funnel": c.cone(radius=0.05, height=0.12, sections=48),
        "capsule_pill": c.capsule(height=0.10, radius=0.025, count=[24, 24]),
        "dumbbell": _manifold(m3.Manifold.cylinder(0.12, 0.012, 0.012, 32, True)
                              + sphere(0.03, 48).translate([0, 0, 0.06])
                              + sphere(0.03, 48).translate([0, 0, -0.06])),
        "pear": _manifold(sphere(0.045, 48) + sphere(0.03, 48).translate([0, 0, 0.05])),
        "wedge_prism": trimesh.convex.convex_hull(np.array(
            [[x, y, z] for (x, y) in ((0, 0), (0.12, 0), (0.0, 0.06)) for z in (0.0, 0.05)])),
        "tetra_toy": trimesh.Trimesh(
            vertices=0.07 * np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float),
            faces=[[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]]),
        "l_bracket": _manifold(m3.Manifold.cube([0.14, 0.03, 0.03], True)
                               + m3.Manifold.cube([0.03, 0.10, 0.03], True).translate([0.055, 0.05, 0])),
    }
    out = {}
    for name, mesh in shapes.items():
        mesh = mesh.copy()
        mesh.apply_translation(-mesh.bounds.mean(axis=0))
        if mesh.volume < 0:
            mesh.invert()
        assert mesh.is_watertight, name
        out[name] = mesh
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for name, mesh in outside_objects().items():
        mesh.export(args.out / f"{name}.obj")
        print(f"{name}: {len(mesh.faces)} faces, extent {np.ptp(mesh.vertices, axis=0).max():.3f} m")


if __name__ == "__main__":
    main()
