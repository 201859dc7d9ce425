"""Renders for the fake dataset (fake_data.py): camera looking at the origin, points splatted.

Adds ``rgb`` (G, R, S, S, 3), ``mask``, ``depth``, ``cam_K`` (G, R, 3, 3) and ``cam_T``
(G, R, 4, 4, world→OpenCV camera) to every shard, as the real builder does; the "render"
splats the hand points (skin colour) and object points (blue) on a plain background.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """World→camera (4, 4), OpenCV axes (x right, y down, z forward), looking at ``target``."""
    z = target - eye
    z /= np.linalg.norm(z)
    up = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    rot = np.stack([x, y, z])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = rot, -rot @ eye
    return T


def add_fake_renders(root: str | Path, views: int = 2, size: int = 64, seed: int = 0) -> Path:
    """Rewrite every shard of ``root`` with render arrays added (uncompressed), and write
    ``objects/sphere.npz`` (a 6.5 cm icosphere: the fake spheres are 5-8 cm)."""
    import trimesh

    root = Path(root)
    (root / "objects").mkdir(exist_ok=True)
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.065)
    np.savez(root / "objects" / "sphere.npz", vertices=sphere.vertices.astype(np.float32),
             faces=sphere.faces.astype(np.int32), category="ball")
    rng = np.random.default_rng(seed)
    f = size * 1.4
    K = np.array([[f, 0, size / 2 - 0.5], [0, f, size / 2 - 0.5], [0, 0, 1]], dtype=np.float32)
    for path in sorted((root / "shards").glob("*.npz")):
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
        g = arrays["object_points"].shape[0]
        rgb = np.zeros((g, views, size, size, 3), np.uint8)
        mask = np.zeros((g, views, size, size), np.uint8)
        cam_T = np.zeros((g, views, 4, 4), np.float32)
        for i in range(g):
            for v in range(views):
                d = rng.normal(size=3)
                T = look_at(0.6 * d / np.linalg.norm(d), np.zeros(3))
                cam_T[i, v] = T
                rgb[i, v] = rng.integers(0, 255, size=3)
                for key, colour, label in (("object_points", (30, 30, 200), 2),
                                           ("hand_points", (220, 170, 140), 1)):
                    cam = arrays[key][i].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
                    uv = cam @ K.T.astype(np.float64)
                    px = np.round(uv[:, :2] / uv[:, 2:]).astype(int)
                    ok = (px >= 0).all(1) & (px < size).all(1)
                    rgb[i, v, px[ok, 1], px[ok, 0]] = colour
                    mask[i, v, px[ok, 1], px[ok, 0]] = label
        arrays.update(rgb=rgb, mask=mask, depth=np.zeros(mask.shape, np.float16),
                      cam_K=np.broadcast_to(K, (g, views, 3, 3)).copy(), cam_T=cam_T)
        np.savez(path, **arrays)
    return root
