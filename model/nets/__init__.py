"""model.nets: encoders, grasping-field decoders, the grasp VAE and the baseline.

``build_model(config)`` builds the network named by ``config["model"]["type"]``
(``gf_vae``, ``baseline`` or ``gf_image``, the single-image reconstruction field);
checkpoints rebuild their network the same way.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from torch import nn


def build_model(config: Mapping[str, Any]) -> nn.Module:
    """Build the network of a full config (uses its ``model`` section)."""
    cfg = config.get("model", config)
    kind = cfg.get("type", "gf_vae")
    if kind == "gf_vae":
        from model.nets.gf_vae import GraspingFieldVAE

        return GraspingFieldVAE.from_config(cfg)
    if kind == "baseline":
        from model.nets.baseline import BaselineVAE

        return BaselineVAE.from_config(cfg)
    if kind == "gf_image":
        from model.nets.image import ImageGraspField

        return ImageGraspField.from_config(cfg)
    raise ValueError(f"unknown model.type {kind!r} (expected gf_vae, baseline or gf_image)")


__all__ = ["build_model"]
