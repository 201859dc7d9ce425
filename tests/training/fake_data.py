"""A tiny synthetic dataset in docs/DATA_FORMAT.md layout with analytic SDFs.

Object: a sphere at the origin (radius 5-8 cm). "Hand": a capsule (radius 1.5 cm, 14 cm
long) lying tangentially 3 mm off the sphere, in a random direction per grasp. Part labels
split the capsule axis into 6 equal bins (0 palm ... 5 little); 255 where |hand_sdf| > 1 cm.
Also a fake differentiable hand layer for the baseline (rigid template + linear blend).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation

HAND_RADIUS = 0.015
HALF_LENGTH = 0.07
FAKE_HAND_SHA256 = hashlib.sha256(b"fake-capsule-hand").hexdigest()


def _segment_closest(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ab = b - a
    s = np.clip(((x - a) @ ab) / (ab @ ab), 0.0, 1.0)
    return a + s[:, None] * ab, s


def _grasp(rng: np.random.Generator, queries: int, points: int) -> dict[str, np.ndarray]:
    radius = rng.uniform(0.05, 0.08)
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    t = np.cross(d, rng.normal(size=3))
    t /= np.linalg.norm(t)
    centre = d * (radius + 0.003 + HAND_RADIUS)
    a, b = centre - HALF_LENGTH * t, centre + HALF_LENGTH * t

    def hand_sdf(x: np.ndarray) -> np.ndarray:
        c, _ = _segment_closest(x, a, b)
        return np.linalg.norm(x - c, axis=1) - HAND_RADIUS

    def object_sdf(x: np.ndarray) -> np.ndarray:
        return np.linalg.norm(x, axis=1) - radius

    def sphere_surface(n: int) -> np.ndarray:
        v = rng.normal(size=(n, 3))
        return radius * v / np.linalg.norm(v, axis=1, keepdims=True)

    def capsule_surface(n: int) -> np.ndarray:
        s = rng.uniform(size=n)
        v = rng.normal(size=(n, 3))
        x = a + s[:, None] * (b - a) + HAND_RADIUS * v / np.linalg.norm(v, axis=1, keepdims=True)
        c, _ = _segment_closest(x, a, b)
        off = x - c
        return c + HAND_RADIUS * off / np.linalg.norm(off, axis=1, keepdims=True)

    near = int(queries * 0.95) // 4
    uniform = queries - 4 * near
    q = np.concatenate([
        capsule_surface(near) + rng.normal(scale=0.015, size=(near, 3)),
        capsule_surface(near) + rng.normal(scale=0.005, size=(near, 3)),
        sphere_surface(near) + rng.normal(scale=0.015, size=(near, 3)),
        sphere_surface(near) + rng.normal(scale=0.005, size=(near, 3)),
        rng.uniform(-0.2, 0.2, size=(uniform, 3)),
    ])
    h = hand_sdf(q)
    _, s = _segment_closest(q, a, b)
    part = np.minimum((s * 6).astype(np.int64), 5).astype(np.uint8)
    part[np.abs(h) > 0.01] = 255
    hand_pts, obj_pts = capsule_surface(points), sphere_surface(points)
    orient = Rotation.from_matrix(np.stack([t, d, np.cross(t, d)], axis=1)).as_rotvec()
    return {
        "query_points": q.astype(np.float16),
        "hand_sdf": h.astype(np.float16),
        "object_sdf": object_sdf(q).astype(np.float16),
        "hand_part": part,
        "object_points": obj_pts.astype(np.float16),
        "object_normals": (obj_pts / radius).astype(np.float16),
        "hand_points": hand_pts.astype(np.float16),
        "hand_normals": np.zeros_like(hand_pts, dtype=np.float16),
        "global_orient": orient.astype(np.float32),
        "hand_pose": (0.1 * rng.normal(size=45)).astype(np.float32),
        "betas": (0.5 * rng.normal(size=10)).astype(np.float32),
        "transl": centre.astype(np.float32),
        # the fake hand layer's root joint sits at its origin: wrist = transl
        "hand_joints": np.repeat(centre[None], 21, axis=0).astype(np.float32),
        "object_index": np.int32(0),
        "grasp_type": np.uint8(0),
        "metrics": np.zeros(6, dtype=np.float32),
    }


def write_fake_dataset(root: str | Path, num_train: int = 4, num_val: int = 2,
                       queries: int = 4096, points: int = 512, seed: int = 0,
                       compressed: bool = False, grasps_per_shard: int = 4) -> Path:
    """Write ``root/manifest.json``, ``root/shards/{train,val}-k.npz`` (+ json sidecars)."""
    root = Path(root)
    (root / "shards").mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    splits: dict[str, list[str]] = {}
    save = np.savez_compressed if compressed else np.savez
    for split, count in (("train", num_train), ("val", num_val)):
        splits[split] = []
        for k, start in enumerate(range(0, count, grasps_per_shard)):
            grasps = [_grasp(rng, queries, points)
                      for _ in range(min(grasps_per_shard, count - start))]
            arrays = {key: np.stack([g[key] for g in grasps]) for key in grasps[0]}
            name = f"{split}-{k:05d}"
            save(root / "shards" / f"{name}.npz", **arrays)
            digest = hashlib.sha256((root / "shards" / f"{name}.npz").read_bytes()).hexdigest()
            (root / "shards" / f"{name}.json").write_text(json.dumps(
                {"num_grasps": len(grasps), "sha256": digest, "object_ids": ["sphere"]}))
            splits[split].append(name)
    manifest = {
        "format_version": 1, "preset": "fake", "seed": seed,
        "hand_model": {"name": "fake-capsule", "sha256": FAKE_HAND_SHA256},
        "objects": [{"id": "sphere", "category": "ball", "split": "train", "scale_m": 0.08}],
        "splits": splits,
        "num_grasps": {"train": num_train, "val": num_val},
        "created_by": "tests/training/fake_data.py",
    }
    (root / "manifest.json").write_text(json.dumps(manifest))
    return root


@dataclass
class FakeHandOutput:
    """Output of :class:`FakeHandLayer`: ``vertices`` (B, V, 3), ``joints`` (B, 16, 3), m."""

    vertices: torch.Tensor
    joints: torch.Tensor


class FakeHandLayer:
    """Differentiable stand-in for the hand layer: rotated linear-blend template + transl."""

    def __init__(self, num_vertices: int = 64, seed: int = 0):
        gen = torch.Generator().manual_seed(seed)
        self.template = 0.04 * torch.randn(num_vertices, 3, generator=gen)
        self.pose_dirs = 0.005 * torch.randn(45, num_vertices * 3, generator=gen)
        self.shape_dirs = 0.002 * torch.randn(10, num_vertices * 3, generator=gen)

    def __call__(self, global_orient: torch.Tensor, hand_pose: torch.Tensor,
                 betas: torch.Tensor, transl: torch.Tensor) -> FakeHandOutput:
        b = global_orient.shape[0]
        local = self.template + (hand_pose @ self.pose_dirs + betas @ self.shape_dirs).reshape(
            b, -1, 3)
        angle = global_orient.norm(dim=1, keepdim=True).clamp_min(1e-8)
        k = global_orient / angle
        kx = torch.zeros(b, 3, 3, dtype=k.dtype)
        kx[:, 0, 1], kx[:, 0, 2], kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
        kx = kx - kx.transpose(1, 2)
        s, c = torch.sin(angle)[..., None], torch.cos(angle)[..., None]
        rot = torch.eye(3) + s * kx + (1 - c) * kx @ kx
        verts = local @ rot.transpose(1, 2) + transl[:, None, :]
        return FakeHandOutput(vertices=verts, joints=verts[:, :16])
