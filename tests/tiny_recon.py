"""A tiny image-GF checkpoint for tests, written by the test itself (never a training run).

The network is randomly initialised, then its decoder is fitted for a few dozen Adam steps
(well under a second) to a fixed scene whatever the image: a "hand" sphere of radius 4 cm
centred 3 cm from the hand root along +x, and an "object" sphere of radius 3.5 cm centred
9 cm along +x — they overlap by 1.5 cm, so contact and penetration metrics are positive.
This gives the pipeline real surfaces to mesh and fit; it is not a reconstruction model.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from model.checkpoint import save_checkpoint
from model.config import GF_SCALE, load_config
from model.nets import build_model

HAND_CENTRE_M = np.array([0.03, 0.0, 0.0])
HAND_RADIUS_M = 0.04
OBJECT_CENTRE_M = np.array([0.09, 0.0, 0.0])
OBJECT_RADIUS_M = 0.035


def tiny_config(branches: int = 1, known_object: bool = False, image_size: int = 32
                ) -> dict[str, Any]:
    """``gf-recon-cpu`` shrunk to a test-sized network."""
    cfg = load_config("gf-recon-cpu")
    cfg["model"]["image_dim"] = 16
    cfg["model"]["image_encoder"] = {"base_width": 4}
    cfg["model"]["decoder"] = {"branches": branches, "width": 32, "num_layers": 4,
                               "skip_layer": 2, "skip_width": 64, "fourier_bands": 0,
                               "dropout": 0.0, "xyz_scale": 4.0}
    if known_object:
        cfg["model"]["image_dim"] = 8
        cfg["model"]["known_object"] = {"code_dim": 8, "hidden_dim": 8, "num_blocks": 2}
    cfg["data"].update({"image_size": image_size, "object_points": 64, "queries_per_grasp": 128,
                        "val_grasps": 2})
    return cfg


def write_tiny_recon_checkpoint(path: str | Path, branches: int = 1, known_object: bool = False,
                                steps: int = 200, seed: int = 0,
                                joints_m: np.ndarray | None = None) -> Path:
    """Write a tiny image-GF checkpoint whose field is the two-sphere scene (module doc).

    ``joints_m`` (21, 3) metres, hand-root frame: add a linear joint head that predicts
    these joints whatever the image (zero weights, the joints as its bias)."""
    torch.manual_seed(seed)
    cfg = tiny_config(branches, known_object)
    if joints_m is not None:
        cfg["model"]["joint_head"] = {"hidden": 0}
    net = build_model(cfg)
    gen = torch.Generator().manual_seed(seed)
    opt = torch.optim.Adam(net.decoder.parameters(), lr=1e-2)
    size = int(cfg["data"]["image_size"])
    hc = torch.tensor(HAND_CENTRE_M * GF_SCALE, dtype=torch.float32)
    oc = torch.tensor(OBJECT_CENTRE_M * GF_SCALE, dtype=torch.float32)
    net.eval()  # BatchNorm statistics stay at their initial values
    for _ in range(steps):
        q = (torch.rand(4, 768, 3, generator=gen) - 0.5) * 2.0  # the whole GF cube
        q[:, :256] = hc + (torch.rand(4, 256, 3, generator=gen) - 0.5) * 0.35  # near the hand
        q[:, 256:512] = oc + (torch.rand(4, 256, 3, generator=gen) - 0.5) * 0.3  # the object
        img = torch.rand(4, 3, size, size, generator=gen)
        obj = torch.randn(4, 64, 3, generator=gen) * 0.1 if known_object else None
        with torch.no_grad():
            latent = net.encode(img, obj)
        out = net.decode(q, latent)
        hand = (q - hc).norm(dim=-1) - HAND_RADIUS_M * GF_SCALE
        objs = (q - oc).norm(dim=-1) - OBJECT_RADIUS_M * GF_SCALE
        loss = ((out["hand_sdf"] - hand.clamp(-0.09, 0.09)).abs().mean()
                + (out["object_sdf"] - objs.clamp(-0.09, 0.09)).abs().mean())
        opt.zero_grad()
        loss.backward()
        opt.step()
    if joints_m is not None:
        with torch.no_grad():
            net.joint_head.weight.zero_()
            net.joint_head.bias.copy_(torch.as_tensor(np.asarray(joints_m) * GF_SCALE).reshape(-1))
    return save_checkpoint(path, net, {"config": cfg, "training_steps": 0,
                                       "hand_model": {"name": "open-hand-right-v1",
                                                      "sha256": None}})


def sphere_scene_image(size: int = 96, seed: int = 0) -> np.ndarray:
    """An (size, size, 3) uint8 test image: plain background, a skin-coloured disc and a blue
    square (what the foreground box should find: the disc and square's union)."""
    rng = np.random.default_rng(seed)
    image = np.empty((size, size, 3), dtype=np.uint8)
    image[:] = (40, 120, 40)
    yy, xx = np.mgrid[:size, :size]
    disc = (xx - size * 0.4) ** 2 + (yy - size * 0.5) ** 2 < (size * 0.15) ** 2
    image[disc] = (220, 170, 140)
    image[int(size * 0.4):int(size * 0.6), int(size * 0.5):int(size * 0.7)] = (30, 30, 200)
    noise = rng.integers(-3, 4, size=image.shape)
    return np.clip(image.astype(np.int16) + noise, 0, 255).astype(np.uint8)
