"""Benchmark adaptive vs dense (paper) mesh extraction on analytic SDFs.

Analytic signed distances stand in for the network: a sphere, a torus, a thin
capsule "finger" and a hand-like union of capsules, about 0.3–0.6 wide in the
GF box [-1, 1]³.  For each shape prints the field queries and seconds of both
modes, the query ratio, and the Chamfer distance between the meshes in cm²
(vertices divided by the GF scale 3.0 to get metres).

Usage: .venv/bin/python scripts/bench_meshing.py [--resolution 128]
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.spatial import cKDTree

from model.geometry.meshing import extract_mesh

GF_SCALE = 3.0  # GF-frame units per metre


def capsule(points: np.ndarray, a, b, radius: float) -> np.ndarray:
    a = np.asarray(a, np.float32)
    b = np.asarray(b, np.float32)
    ab = b - a
    t = np.clip((points - a) @ ab / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1) - radius


def sphere(points: np.ndarray) -> np.ndarray:
    return np.linalg.norm(points - [0.05, -0.03, 0.02], axis=1) - 0.25


def torus(points: np.ndarray) -> np.ndarray:
    q = np.stack([np.linalg.norm(points[:, :2], axis=1) - 0.22, points[:, 2]], axis=1)
    return np.linalg.norm(q, axis=1) - 0.06


def finger(points: np.ndarray) -> np.ndarray:
    return capsule(points, (-0.2, -0.1, 0.05), (0.2, 0.12, -0.05), 0.025)


def hand(points: np.ndarray) -> np.ndarray:
    palm = capsule(points, (-0.08, 0.0, 0.0), (0.08, 0.0, 0.0), 0.09)
    parts = [palm]
    for x, length in zip((-0.09, -0.03, 0.03, 0.09), (0.22, 0.26, 0.25, 0.2), strict=True):
        parts.append(capsule(points, (x, 0.05, 0.0), (x * 1.2, 0.05 + length, 0.02), 0.025))
    parts.append(capsule(points, (-0.12, -0.02, 0.0), (-0.3, 0.12, 0.05), 0.03))  # thumb
    return np.min(np.stack(parts), axis=0)


SHAPES = {"sphere": sphere, "torus": torus, "finger": finger, "hand": hand}


def chamfer_cm2(vertices_a: np.ndarray, vertices_b: np.ndarray) -> float:
    """Mean squared NN distance both ways, summed; GF-frame vertices -> cm²."""
    a = vertices_a / GF_SCALE * 100.0
    b = vertices_b / GF_SCALE * 100.0
    d_ab, _ = cKDTree(b).query(a)
    d_ba, _ = cKDTree(a).query(b)
    return float(np.mean(d_ab**2) + np.mean(d_ba**2))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolution", type=int, default=128)
    parser.add_argument("--lipschitz", type=float, default=1.0)
    args = parser.parse_args()
    header = (
        f"{'shape':8s} {'dense q':>10s} {'dense s':>8s} {'adapt q':>9s} {'adapt s':>8s} "
        f"{'ratio':>6s} {'chamfer cm2':>12s} {'faces d/a':>14s}"
    )
    print(header)
    for name, sdf in SHAPES.items():
        dense = extract_mesh(sdf, mode="dense", resolution=args.resolution)
        adaptive = extract_mesh(
            sdf, mode="adaptive", resolution=args.resolution, lipschitz=args.lipschitz
        )
        ratio = dense.num_queries / adaptive.num_queries
        cd = chamfer_cm2(dense.vertices, adaptive.vertices)
        print(
            f"{name:8s} {dense.num_queries:10d} {dense.timings['total']:8.2f} "
            f"{adaptive.num_queries:9d} {adaptive.timings['total']:8.2f} {ratio:6.1f} "
            f"{cd:12.2e} {len(dense.faces):7d}/{len(adaptive.faces):d}"
        )


if __name__ == "__main__":
    main()
