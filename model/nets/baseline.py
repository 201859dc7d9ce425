"""The paper's baseline: the grasp VAE with a decoder that regresses hand parameters.

Same object encoder and object-conditioned hand encoder as
:class:`model.nets.gf_vae.GraspingFieldVAE`; the grasping-field decoder is replaced by FC
layers that map ``[z_hand, object_code]`` to hand-model parameters:

- ``global_orient`` (B, 3) axis-angle (regressed as a 6D rotation, Zhou et al. 2019, or
  directly as axis-angle, config ``orient_repr``),
- ``hand_pose`` (B, 45) 15 × axis-angle, ``betas`` (B, 10),
- ``transl`` (B, 3) **metres** (regressed in GF units and divided by ``GF_SCALE``).

Its loss needs a differentiable hand layer; it is written against a callable
``hand_layer(global_orient=, hand_pose=, betas=, transl=) -> obj with .vertices (B, V, 3)``
(metres) so this module does not depend on the hand package internals.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import torch
from torch import nn
from torch.nn import functional as F

from model.config import GF_SCALE
from model.nets.pointnet import HandEncoder, ResnetPointnet

HandLayer = Callable[..., Any]
"""``hand_layer(global_orient=, hand_pose=, betas=, transl=)`` → object with ``.vertices``."""

PARAM_DIMS = {"hand_pose": 45, "betas": 10, "transl": 3}


def rot6d_to_matrix(rot6d: torch.Tensor) -> torch.Tensor:
    """6D rotation (first two matrix columns) → rotation matrix by Gram-Schmidt.

    Parameters
    ----------
    rot6d : (..., 6) float

    Returns
    -------
    (..., 3, 3) float, columns ``b1, b2, b1 × b2``
    """
    a1, a2 = rot6d[..., :3], rot6d[..., 3:]
    b1 = F.normalize(a1, dim=-1)
    b2 = F.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def matrix_to_axis_angle(matrix: torch.Tensor) -> torch.Tensor:
    """Rotation matrix → axis-angle via a unit quaternion (stable for all angles).

    Parameters
    ----------
    matrix : (..., 3, 3) float

    Returns
    -------
    (..., 3) float, radians
    """
    m = matrix
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    trace = m00 + m11 + m22
    # Four candidate quaternions (Shepperd); pick the best-conditioned one per rotation.
    cands = torch.stack(
        [
            torch.stack([1 + trace, m21 - m12, m02 - m20, m10 - m01], -1),
            torch.stack([m21 - m12, 1 + m00 - m11 - m22, m01 + m10, m02 + m20], -1),
            torch.stack([m02 - m20, m01 + m10, 1 - m00 + m11 - m22, m12 + m21], -1),
            torch.stack([m10 - m01, m02 + m20, m12 + m21, 1 - m00 - m11 + m22], -1),
        ],
        dim=-2,
    )  # (..., 4, 4)
    diag = torch.stack([trace, m00, m11, m22], -1)
    best = diag.argmax(-1)
    quat = torch.gather(cands, -2, best[..., None, None].expand(*best.shape, 1, 4)).squeeze(-2)
    quat = F.normalize(quat, dim=-1)
    quat = torch.where(quat[..., :1] < 0, -quat, quat)  # w ≥ 0: angle in [0, π]
    vec = quat[..., 1:]
    sin_half = vec.norm(dim=-1, keepdim=True)
    angle = 2 * torch.atan2(sin_half, quat[..., :1])
    # angle / sin(angle/2) → 2 as the angle → 0.
    small = sin_half <= 1e-6
    scale = torch.where(small, torch.full_like(angle, 2.0), angle / sin_half.clamp_min(1e-6))
    return vec * scale


class BaselineVAE(nn.Module):
    """Conditional VAE regressing hand parameters (the paper's baseline).

    Parameters
    ----------
    object_dim, hand_latent_dim : int
        Code widths (256, 256).
    encoder : mapping
        ``hidden_dim``, ``num_blocks`` as for the grasping-field VAE.
    regressor : mapping
        ``widths`` (list of hidden FC widths, default ``[512, 512, 512]``), ``dropout``
        (0.0), ``orient_repr`` (``"rot6d"`` or ``"axis_angle"``).
    """

    def __init__(
        self,
        object_dim: int = 256,
        hand_latent_dim: int = 256,
        encoder: Mapping[str, Any] | None = None,
        regressor: Mapping[str, Any] | None = None,
    ):
        super().__init__()
        encoder = dict(encoder or {})
        regressor = dict(regressor or {})
        hidden = int(encoder.get("hidden_dim", 256))
        blocks = int(encoder.get("num_blocks", 5))
        self.object_dim = object_dim
        self.hand_latent_dim = hand_latent_dim
        self.latent_dim = object_dim + hand_latent_dim
        self.orient_repr = str(regressor.get("orient_repr", "rot6d"))
        if self.orient_repr not in ("rot6d", "axis_angle"):
            raise ValueError(f"orient_repr must be rot6d or axis_angle, got {self.orient_repr}")
        self.object_encoder = ResnetPointnet(object_dim, hidden, num_blocks=blocks)
        self.hand_encoder = HandEncoder(hand_latent_dim, object_dim, hidden, num_blocks=blocks)
        widths = [int(w) for w in regressor.get("widths", [512, 512, 512])]
        dropout = float(regressor.get("dropout", 0.0))
        layers: list[nn.Module] = []
        fan_in = self.latent_dim
        for w in widths:
            layers += [nn.Linear(fan_in, w), nn.ReLU(), nn.Dropout(dropout)]
            fan_in = w
        self.mlp = nn.Sequential(*layers)
        orient_dim = 6 if self.orient_repr == "rot6d" else 3
        self.head = nn.Linear(fan_in, orient_dim + sum(PARAM_DIMS.values()))
        # Start near the identity rotation / zero pose, so the first hands are sane.
        nn.init.zeros_(self.head.weight)
        with torch.no_grad():
            self.head.bias.zero_()
            if self.orient_repr == "rot6d":
                self.head.bias[:6] = torch.tensor([1.0, 0, 0, 0, 1.0, 0])

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> BaselineVAE:
        """Build from a ``model`` config section (``type: baseline``)."""
        return cls(
            object_dim=int(cfg.get("object_dim", 256)),
            hand_latent_dim=int(cfg.get("hand_latent_dim", 256)),
            encoder=cfg.get("encoder"),
            regressor=cfg.get("regressor"),
        )

    def encode_object(self, object_points: torch.Tensor) -> torch.Tensor:
        """(B, N, 3) GF-frame object points → (B, object_dim) code."""
        return self.object_encoder(object_points)

    def encode(
        self, object_points: torch.Tensor, hand_points: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, N, 3) GF-frame clouds → ``mu, log_std`` (B, hand_latent_dim)."""
        return self.hand_encoder(hand_points, self.encode_object(object_points))

    def sample_latent(self, object_code: torch.Tensor, num: int, seed: int) -> torch.Tensor:
        """``(B * num, latent_dim)`` latents with z from N(0, I), seeded; object-major rows."""
        gen = torch.Generator(device="cpu").manual_seed(int(seed))
        z = torch.randn(object_code.shape[0] * num, self.hand_latent_dim, generator=gen)
        z = z.to(device=object_code.device, dtype=object_code.dtype)
        return torch.cat([z, object_code.repeat_interleave(num, dim=0)], dim=1)

    def decode(self, latent: torch.Tensor) -> dict[str, torch.Tensor]:
        """Regress hand parameters.

        Parameters
        ----------
        latent : (B, latent_dim) float

        Returns
        -------
        dict
            ``global_orient`` (B, 3) axis-angle, ``hand_pose`` (B, 45), ``betas`` (B, 10),
            ``transl`` (B, 3) metres.
        """
        out = self.head(self.mlp(latent))
        k = 6 if self.orient_repr == "rot6d" else 3
        orient = out[:, :k]
        if self.orient_repr == "rot6d":
            orient = matrix_to_axis_angle(rot6d_to_matrix(orient))
        hand_pose, betas, transl = torch.split(out[:, k:], list(PARAM_DIMS.values()), dim=1)
        return {
            "global_orient": orient,
            "hand_pose": hand_pose,
            "betas": betas,
            "transl": transl / GF_SCALE,
        }

    def forward(
        self, object_points: torch.Tensor, hand_points: torch.Tensor, sample_posterior: bool = True
    ) -> dict[str, torch.Tensor]:
        """Training pass: :meth:`decode` outputs plus ``mu``, ``log_std``."""
        object_code = self.encode_object(object_points)
        mu, log_std = self.hand_encoder(hand_points, object_code)
        z = mu + torch.exp(log_std) * torch.randn_like(mu) if sample_posterior else mu
        out = self.decode(torch.cat([z, object_code], dim=1))
        out["mu"] = mu
        out["log_std"] = log_std
        return out

    @staticmethod
    def hand_vertices(params: Mapping[str, torch.Tensor], hand_layer: HandLayer) -> torch.Tensor:
        """Hand vertices in the GF frame, ``(B, V, 3)``, from parameters via ``hand_layer``."""
        out = hand_layer(
            global_orient=params["global_orient"],
            hand_pose=params["hand_pose"],
            betas=params["betas"],
            transl=params["transl"],
        )
        return out.vertices * GF_SCALE
