"""Evaluating a grasping-field network: one latent as a field, meshing boxes, part labels.

The GF-VAE decodes GF-frame query points (metres × ``GF_SCALE``, object-centric) with
one decoder latent into a hand SDF, an object SDF (GF units) and part logits. These
helpers wrap that as the numpy fields :func:`model.geometry.meshing.extract_mesh`
consumes, evaluate it in small chunks (1–4k points are fastest for the MLP on CPU) under
optional bfloat16 autocast, and choose the meshing box.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
from numpy.typing import NDArray

from model.geometry.frames import GF_SCALE
from model.geometry.meshing import MeshResult, extract_mesh

HAND_REACH_M = 0.20
"""How far (metres) beyond the object's bounding box the hand can lie."""

DEFAULT_CHUNK = 4096


@dataclass
class FieldOutputs:
    """Decoded field values at a set of points (numpy, float32).

    Attributes
    ----------
    hand_sdf, object_sdf : (Q,) GF units (divide by ``GF_SCALE`` for metres)
    part_logits : (Q, 6)
    """

    hand_sdf: NDArray[np.float32]
    object_sdf: NDArray[np.float32]
    part_logits: NDArray[np.float32]


class LatentField:
    """The grasping field of one decoder latent, evaluated in chunks.

    Parameters
    ----------
    net : GraspingFieldVAE
        Anything with ``decode(query_points (1, Q, 3), latent (1, D)) -> dict``.
    latent : (D,) or (1, D) tensor
    chunk_size : int
        Points per decoder call.
    bf16 : bool
        CPU bfloat16 autocast (2.5–4× faster on this CPU; see ``docs/PIPELINE.md`` for
        the measured surface tolerance).
    """

    def __init__(self, net: torch.nn.Module, latent: torch.Tensor,
                 chunk_size: int = DEFAULT_CHUNK, bf16: bool = True) -> None:
        self.net = net
        self.latent = latent.reshape(1, -1).float()
        self.chunk_size = int(chunk_size)
        self.bf16 = bool(bf16)
        self.num_queries = 0

    def _decode(self, points: torch.Tensor) -> dict[str, torch.Tensor]:
        with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.bf16):
            out = self.net.decode(points[None], self.latent.to(points.device))
        self.num_queries += int(points.shape[0])
        return {k: v[0].float() for k, v in out.items()}

    def evaluate(self, points_gf: NDArray[np.floating]) -> FieldOutputs:
        """All outputs at ``points_gf`` (Q, 3), GF frame."""
        pts = torch.as_tensor(np.asarray(points_gf, dtype=np.float32))
        hand, obj, logits = [], [], []
        for start in range(0, len(pts), self.chunk_size):
            out = self._decode(pts[start:start + self.chunk_size])
            hand.append(out["hand_sdf"])
            obj.append(out["object_sdf"])
            logits.append(out["part_logits"])
        if not hand:
            return FieldOutputs(np.zeros(0, np.float32), np.zeros(0, np.float32),
                                np.zeros((0, 6), np.float32))
        return FieldOutputs(torch.cat(hand).numpy(), torch.cat(obj).numpy(),
                            torch.cat(logits).numpy())

    def sdf(self, which: Literal["hand_sdf", "object_sdf"] = "hand_sdf"):
        """A numpy field ``(n, 3) GF -> (n,) GF units`` for :func:`extract_mesh`."""

        def field(points: NDArray[np.float32]) -> NDArray[np.float32]:
            pts = torch.from_numpy(np.ascontiguousarray(points, dtype=np.float32))
            return self._decode(pts)[which].reshape(-1).numpy()

        return field

    def object_sdf_torch(self, points_gf: torch.Tensor) -> torch.Tensor:
        """Differentiable object SDF (GF units) at (B, N, 3) GF points, float32, no autocast."""
        b = points_gf.shape[0]
        out = self.net.decode(points_gf, self.latent.expand(b, -1))
        return out["object_sdf"]


def meshing_bounds(object_points_gf: NDArray[np.floating],
                   reach_m: float = HAND_REACH_M) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The first-stage meshing box: the object's box grown by the hand's reach, in [-1, 1]³.

    Parameters
    ----------
    object_points_gf : (N, 3) GF frame
    reach_m : metres added on every side

    Returns
    -------
    lo, hi : (3,) GF frame
    """
    pts = np.asarray(object_points_gf, dtype=np.float64)
    pad = reach_m * GF_SCALE
    lo = np.maximum(pts.min(axis=0) - pad, -1.0)
    hi = np.minimum(pts.max(axis=0) + pad, 1.0)
    return lo, hi


def extract_hand_mesh(field: LatentField, bounds: tuple[NDArray[np.float64], NDArray[np.float64]],
                      mode: Literal["adaptive", "dense"] = "adaptive", resolution: int = 128,
                      initial_resolution: int = 32, lipschitz: float = 1.0) -> MeshResult:
    """The hand surface of one latent (GF frame); see :func:`extract_mesh`."""
    return extract_mesh(field.sdf("hand_sdf"), bounds, mode=mode, resolution=resolution,
                        initial_resolution=initial_resolution, chunk_size=field.chunk_size,
                        lipschitz=lipschitz)


def vertex_parts(field: LatentField, vertices_gf: NDArray[np.floating]) -> NDArray[np.int64]:
    """Part label (0 palm .. 5 little) of each mesh vertex from the part head, (V,) int64."""
    if len(vertices_gf) == 0:
        return np.zeros(0, np.int64)
    return field.evaluate(vertices_gf).part_logits.argmax(axis=1).astype(np.int64)
