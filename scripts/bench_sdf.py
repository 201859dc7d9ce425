"""Benchmark exact mesh SDF queries: ours (libigl AABB + pseudonormals) vs trimesh.

Usage: python scripts/bench_sdf.py [--points 200000] [--trimesh-points 2000]

Prints points/s for ``model.geometry.sdf.MeshSDF`` (and the one-shot
``signed_distance``), for ``trimesh.proximity.signed_distance`` on the same
~2,000-face mesh and the same points (fewer for trimesh, it is slow), the
ratio, the analytic-sphere error, and the SDFGrid evaluation speed.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("IGL_NUM_THREADS", "1")

import numpy as np
import torch
import trimesh

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from model.geometry.sdf import MeshSDF, SDFGrid, signed_distance


def best_time(fn, repeats: int = 3) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=200_000)
    parser.add_argument("--trimesh-points", type=int, default=2_000)
    args = parser.parse_args()
    torch.set_num_threads(1)

    mesh = trimesh.creation.capsule(height=0.1, radius=0.03, count=[32, 32])
    vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    rng = np.random.default_rng(0)
    lo, hi = vertices.min(0) - 0.03, vertices.max(0) + 0.03
    points = rng.uniform(lo, hi, size=(args.points, 3))
    print(f"mesh: capsule, {len(faces)} faces, watertight={mesh.is_watertight}")

    sdf = MeshSDF(vertices, faces)
    ours_rate = len(points) / best_time(lambda: sdf(points))
    oneshot_rate = len(points) / best_time(lambda: signed_distance(points, vertices, faces))
    print(f"ours  MeshSDF             : {ours_rate:12,.0f} points/s ({len(points)} points)")
    print(f"ours  signed_distance     : {oneshot_rate:12,.0f} points/s (tree built per call)")
    for n in (100, 778):
        small = points[:n]
        dt = best_time(lambda small=small: [sdf(small) for _ in range(20)]) / 20
        print(f"ours  MeshSDF, {n:4d} points: {dt * 1e6:10.0f} us per call")

    few = points[: args.trimesh_points]
    try:
        theirs = trimesh.proximity.signed_distance(mesh, few[:10])  # builds trimesh's r-tree
    except ImportError as error:  # trimesh needs the optional `rtree` package
        print(f"trimesh signed_distance   : skipped ({error})")
    else:
        trimesh_rate = len(few) / best_time(
            lambda: trimesh.proximity.signed_distance(mesh, few), 1
        )
        print(f"trimesh signed_distance   : {trimesh_rate:12,.0f} points/s ({len(few)} points)")
        print(f"speed-up ours / trimesh   : {ours_rate / trimesh_rate:12,.1f} x")
        # trimesh's sign is positive inside.
        theirs = trimesh.proximity.signed_distance(mesh, few)
        print(f"max |ours - (-trimesh)|   : {np.abs(sdf(few) + theirs).max():.2e} m")

    radius = 0.05
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=radius)
    dirs = rng.normal(size=(20000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    dist = rng.uniform(0.005, 0.1, size=20000)
    err = signed_distance(dirs * dist[:, None], sphere.vertices, sphere.faces) - (dist - radius)
    print(f"icosphere(5) r=5 cm, {len(sphere.faces)} faces: max |sdf - analytic| = "
          f"{np.abs(err).max() * 1e3:.4f} mm (tessellation-bounded)")

    grid = SDFGrid.from_mesh(vertices, faces, resolution=64)
    for n in (778, 100_000):
        query = torch.as_tensor(rng.uniform(lo, hi, size=(n, 3)), dtype=torch.float32)
        forward = best_time(lambda query=query: [grid(query) for _ in range(10)]) / 10

        def step(query=query) -> None:
            for _ in range(10):
                p = query.clone().requires_grad_(True)
                grid(p).sum().backward()

        backward = best_time(step) / 10
        print(f"SDFGrid 64^3 float32, {n:6d} points: forward {n / forward:12,.0f} points/s, "
              f"forward+backward {n / backward:12,.0f} points/s")


if __name__ == "__main__":
    main()
