"""Fixtures for the pipeline tests: a tiny GF checkpoint that knows one grasp, a dataset.

The tiny grasping field is fitted (in a few seconds) to one analytic scene: the real
open hand, posed around a 4 cm sphere, as hand SDF + part labels, and the sphere as
object SDF, for random hand latents (so every latent decodes roughly the same grasp).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from pipeline_scenes import SPHERE_RADIUS, sphere_mesh

from model.checkpoint import save_checkpoint
from model.config import load_config
from model.geometry.frames import GF_SCALE
from model.geometry.sampling import sample_surface
from model.geometry.sdf import MeshSDF
from model.hand import load_hand_model
from model.nets import build_model

torch.set_num_threads(1)

TINY_GF = """\
inherit_from: default.yaml
model:
  object_dim: 16
  hand_latent_dim: 8
  encoder: {hidden_dim: 16, num_blocks: 2}
  decoder: {width: 128, num_layers: 5, skip_layer: 3, skip_width: 192, dropout: 0.0}
data: {object_points: 128, hand_points: 64, queries_per_grasp: 256}
"""
TINY_BASELINE = """\
inherit_from: default.yaml
model:
  type: baseline
  object_dim: 16
  hand_latent_dim: 8
  encoder: {hidden_dim: 16, num_blocks: 2}
  regressor: {widths: [32]}
data: {object_points: 128, hand_points: 64, queries_per_grasp: 0}
"""


def scene_params() -> dict[str, np.ndarray]:
    """Hand parameters of a grasp with the palm on the sphere (object frame, metres)."""
    hand = load_hand_model()
    pose = hand.hands_mean.numpy()[None].astype(np.float32)
    orient = np.array([[np.pi / 2, 0.0, 0.0]], np.float32)  # palm (-y) turned to -z
    with torch.no_grad():
        out = hand(torch.as_tensor(orient), torch.as_tensor(pose))
    v = out.vertices[0].numpy()
    palm = v[hand.vertex_parts == 0]
    # put the palm centroid 1.2 radii above the sphere centre along +z
    transl = np.array([0.0, 0.0, SPHERE_RADIUS + 0.012]) - palm.mean(0) * np.array([1, 1, 0]) \
        - np.array([0, 0, palm[:, 2].min()])
    return {"global_orient": orient[0], "hand_pose": pose[0],
            "betas": np.zeros(10, np.float32), "transl": transl.astype(np.float32)}


def _train_tiny_field(net: torch.nn.Module, steps: int = 500) -> None:
    hand = load_hand_model()
    p = scene_params()
    with torch.no_grad():
        hv = hand(**{k: torch.as_tensor(v)[None] for k, v in p.items()}).vertices[0].numpy()
    sv, sf = sphere_mesh()
    rng = np.random.default_rng(0)
    hs, _, _ = sample_surface(hv, hand.faces, 6000, 0)
    ss, _, _ = sample_surface(sv, sf, 2000, 1)
    q = np.concatenate([hs + rng.normal(scale=s, size=hs.shape) for s in (0.003, 0.01)]
                       + [ss + rng.normal(scale=0.01, size=ss.shape),
                          rng.uniform(-0.15, 0.15, size=(2000, 3))])
    hand_sdf = MeshSDF(hv, hand.faces, "winding_number")
    hd, face_ids, _ = hand_sdf.query(q)
    od = np.linalg.norm(q, axis=1) - SPHERE_RADIUS
    parts = np.asarray(hand.face_parts)[face_ids]
    parts[np.abs(hd) > 0.01] = -1
    qt = torch.as_tensor(q * GF_SCALE, dtype=torch.float32)[None]
    clamp = 0.09  # near the tanh range: an SDF-like field, cheap to mesh adaptively
    ht = torch.as_tensor(hd * GF_SCALE, dtype=torch.float32).clamp(-clamp, clamp)[None]
    ot = torch.as_tensor(od * GF_SCALE, dtype=torch.float32).clamp(-clamp, clamp)[None]
    pt = torch.as_tensor(parts)[None]
    cloud = torch.as_tensor(ss[:128] * GF_SCALE, dtype=torch.float32)[None]
    torch.manual_seed(0)
    opt = torch.optim.Adam(net.parameters(), lr=5e-3)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=200, gamma=0.4)
    for _ in range(steps):
        code = net.encode_object(cloud)
        z = torch.randn(1, net.hand_latent_dim)
        idx = torch.randint(0, qt.shape[1], (4096,))
        out = net.decode(qt[:, idx], torch.cat([z, code], 1))
        loss = ((out["hand_sdf"].clamp(-clamp, clamp) - ht[:, idx]).abs().mean()
                + (out["object_sdf"].clamp(-clamp, clamp) - ot[:, idx]).abs().mean()
                + 0.05 * torch.nn.functional.cross_entropy(out["part_logits"][0], pt[0, idx],
                                                           ignore_index=-1))
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    net.eval()


class AnalyticGraspField(torch.nn.Module):
    """A perfect 'network' for the scene: exact hand SDF (grid) and sphere SDF, true parts.

    Same interface as ``GraspingFieldVAE`` (GF frame in, GF units out). The hand latent's
    first coordinate turns the hand about the sphere's z axis (0.3 rad per unit), so
    seeds give different, reproducible grasps.
    """

    def __init__(self, resolution: int = 72) -> None:
        super().__init__()
        from model.geometry.sdf import SDFGrid

        hand = load_hand_model()
        p = scene_params()
        with torch.no_grad():
            hv = hand(**{k: torch.as_tensor(v)[None] for k, v in p.items()}).vertices[0]
        self.hand_vertices = hv.numpy()
        self.sdf = SDFGrid.from_mesh(self.hand_vertices, hand.faces, resolution=resolution,
                                     padding=0.06, sign_type="winding_number")
        self.vertex_parts = torch.as_tensor(hand.vertex_parts)
        self.hand_latent_dim = 4
        self.latent_dim = 8

    def encode_object(self, object_points: torch.Tensor) -> torch.Tensor:
        return torch.zeros(object_points.shape[0], 4)

    def sample_latent(self, object_code: torch.Tensor, num: int, seed: int) -> torch.Tensor:
        gen = torch.Generator().manual_seed(int(seed))
        z = torch.randn(object_code.shape[0] * num, 4, generator=gen)
        return torch.cat([z, object_code.repeat_interleave(num, 0)], 1)

    def decode(self, query_points: torch.Tensor, latent: torch.Tensor) -> dict[str, torch.Tensor]:
        x = query_points.float() / GF_SCALE
        angle = -0.3 * latent[:, 0].float()
        c, s = torch.cos(angle)[:, None], torch.sin(angle)[:, None]
        local = torch.stack([c * x[..., 0] - s * x[..., 1], s * x[..., 0] + c * x[..., 1],
                             x[..., 2]], -1)
        hand_sdf = self.sdf(local)
        d = torch.cdist(local, torch.as_tensor(self.hand_vertices, dtype=local.dtype)[None]
                        .expand(local.shape[0], -1, -1))
        logits = torch.nn.functional.one_hot(self.vertex_parts[d.argmin(-1)], 6).float() * 10
        object_sdf = x.norm(dim=-1) - SPHERE_RADIUS
        return {"hand_sdf": hand_sdf * GF_SCALE, "object_sdf": object_sdf * GF_SCALE,
                "part_logits": logits}


@pytest.fixture(scope="session")
def analytic_net() -> AnalyticGraspField:
    return AnalyticGraspField()


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny GF-VAE checkpoint whose field holds one hand around a 4 cm sphere."""
    root = tmp_path_factory.mktemp("tiny_ckpt")
    (root / "tiny.yaml").write_text(TINY_GF)
    cfg = load_config(root / "tiny.yaml")
    torch.manual_seed(0)
    net = build_model(cfg)
    _train_tiny_field(net)
    hand = load_hand_model()
    return save_checkpoint(root / "tiny-gf.safetensors", net, {
        "config": cfg, "hand_model": {"name": hand.name, "sha256": hand.sha256},
        "training_steps": 500, "evaluation": {"note": "test fixture"}})


@pytest.fixture(scope="session")
def tiny_baseline(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An untrained tiny baseline checkpoint (structure only)."""
    root = tmp_path_factory.mktemp("tiny_base")
    (root / "tiny.yaml").write_text(TINY_BASELINE)
    cfg = load_config(root / "tiny.yaml")
    torch.manual_seed(0)
    return save_checkpoint(root / "tiny-baseline.safetensors", build_model(cfg), {"config": cfg})


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A dataset with one test object (the sphere) and two stored grasps."""
    root = tmp_path_factory.mktemp("tiny_data")
    (root / "objects").mkdir()
    (root / "shards").mkdir()
    v, f = sphere_mesh()
    np.savez(root / "objects" / "sphere-0.npz", vertices=v.astype(np.float32),
             faces=f.astype(np.int32), category=np.array("ball"))
    p = scene_params()
    arrays = {k: np.stack([val, val]) for k, val in p.items()}
    arrays["object_index"] = np.zeros(2, np.int32)
    np.savez(root / "shards" / "test-00000.npz", **arrays)
    (root / "manifest.json").write_text(json.dumps({
        "format_version": 1, "objects": [{"id": "sphere-0", "category": "ball",
                                          "split": "test", "scale_m": 0.08}],
        "splits": {"test": ["test-00000"]}, "num_grasps": {"test": 2}}))
    return root


@pytest.fixture(scope="session")
def object_cloud() -> np.ndarray:
    """(2000, 3) surface samples of the 4 cm sphere, metres."""
    v, f = sphere_mesh()
    return sample_surface(v, f, 2000, 3)[0]
