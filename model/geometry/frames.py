"""The GF frame: the coordinates the networks see.

GF-frame coordinates are metric coordinates times one global scale,
``GF_SCALE = 3``. Why 3: a grasp scene is an object of up to ~25 cm with a
hand (~19 cm long) wrapped around it; centred on the object (synthesis) or
on the hand root (reconstruction) it fits in a ball of radius ~0.33 m, which
``GF_SCALE`` maps into [-1, 1]³, the range the decoder's input layer and the
mesh-extraction grid (the unit cube) assume. A single scale keeps distances
metric up to one constant, so SDFs scale exactly like coordinates and the
clamp δ = 1 cm becomes ``CLAMP_DELTA_GF = 0.03``.

Centring (which point is the origin) is the caller's business; these helpers
only scale.
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np
import torch

__all__ = [
    "CLAMP_DELTA_GF",
    "CLAMP_DELTA_M",
    "GF_SCALE",
    "from_gf_frame",
    "sdf_from_gf",
    "sdf_to_gf",
    "to_gf_frame",
]

GF_SCALE: float = 3.0
"""GF-frame units per metre."""

CLAMP_DELTA_M: float = 0.01
"""SDF clamp δ of the reconstruction loss, metres (paper: 1 cm)."""

CLAMP_DELTA_GF: float = CLAMP_DELTA_M * GF_SCALE
"""The same clamp in GF-frame units."""

Value = TypeVar("Value", float, np.ndarray, torch.Tensor)


def to_gf_frame(points_m: Value) -> Value:
    """Points (..., 3) or any coordinates, metres -> GF frame."""
    return points_m * GF_SCALE


def from_gf_frame(points_gf: Value) -> Value:
    """Points (..., 3) in the GF frame -> metres."""
    return points_gf / GF_SCALE


def sdf_to_gf(sdf_m: Value) -> Value:
    """Signed distances, metres -> GF-frame units (same scale as points)."""
    return sdf_m * GF_SCALE


def sdf_from_gf(sdf_gf: Value) -> Value:
    """Signed distances, GF-frame units -> metres."""
    return sdf_gf / GF_SCALE
