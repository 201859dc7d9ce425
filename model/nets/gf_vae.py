"""Generative grasping field: a conditional VAE over hands given an object point cloud.

Object code ``c = E_o(object_points)`` (256-d), hand posterior
``q(z | hand_points, c) = N(mu, exp(log_std)^2)`` (256-d, hand encoder conditioned on
``c``), decoder latent ``[z, c]`` (512-d) → hand SDF, object SDF, part logits at query
points. At inference ``z ~ N(0, I)``. All points are in the GF frame (metres ×
``GF_SCALE``, object-centric), SDFs in GF units.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from torch import nn

from model.nets.decoder import build_decoder
from model.nets.pointnet import HandEncoder, ResnetPointnet


class GraspingFieldVAE(nn.Module):
    """Conditional VAE with a grasping-field decoder.

    Parameters
    ----------
    object_dim : int
        Object code width (256).
    hand_latent_dim : int
        Hand latent width (256).
    encoder : mapping
        ``hidden_dim`` (256: point features 512 wide) and ``num_blocks`` (5).
    decoder : mapping
        See :func:`model.nets.decoder.build_decoder`.
    """

    def __init__(
        self,
        object_dim: int = 256,
        hand_latent_dim: int = 256,
        encoder: Mapping[str, Any] | None = None,
        decoder: Mapping[str, Any] | None = None,
    ):
        super().__init__()
        encoder = dict(encoder or {})
        hidden = int(encoder.get("hidden_dim", 256))
        blocks = int(encoder.get("num_blocks", 5))
        self.object_dim = object_dim
        self.hand_latent_dim = hand_latent_dim
        self.latent_dim = object_dim + hand_latent_dim
        self.object_encoder = ResnetPointnet(object_dim, hidden, num_blocks=blocks)
        self.hand_encoder = HandEncoder(hand_latent_dim, object_dim, hidden, num_blocks=blocks)
        self.decoder = build_decoder(self.latent_dim, decoder or {})

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> GraspingFieldVAE:
        """Build from a ``model`` config section (``type: gf_vae``)."""
        return cls(
            object_dim=int(cfg.get("object_dim", 256)),
            hand_latent_dim=int(cfg.get("hand_latent_dim", 256)),
            encoder=cfg.get("encoder"),
            decoder=cfg.get("decoder"),
        )

    def encode_object(self, object_points: torch.Tensor) -> torch.Tensor:
        """Object code.

        Parameters
        ----------
        object_points : (B, N, 3) float, GF frame

        Returns
        -------
        (B, object_dim) float
        """
        return self.object_encoder(object_points)

    def encode(
        self, object_points: torch.Tensor, hand_points: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Hand posterior given both point clouds.

        Parameters
        ----------
        object_points, hand_points : (B, N, 3) float, GF frame

        Returns
        -------
        mu, log_std : (B, hand_latent_dim) float each
        """
        return self.hand_encoder(hand_points, self.encode_object(object_points))

    def sample_latent(self, object_code: torch.Tensor, num: int, seed: int) -> torch.Tensor:
        """Decoder latents with the hand part drawn from the prior N(0, I).

        Parameters
        ----------
        object_code : (B, object_dim) float
        num : int
            Samples per object.
        seed : int
            Seeds a private ``torch.Generator`` (CPU), so the same seed gives the same
            latents whatever the global RNG state.

        Returns
        -------
        (B * num, latent_dim) float
            Object-major: rows ``i * num ... (i + 1) * num - 1`` belong to object ``i``;
            columns ``[z_hand, object_code]``.
        """
        gen = torch.Generator(device="cpu").manual_seed(int(seed))
        b = object_code.shape[0]
        z = torch.randn(b * num, self.hand_latent_dim, generator=gen, dtype=torch.float32)
        z = z.to(device=object_code.device, dtype=object_code.dtype)
        return torch.cat([z, object_code.repeat_interleave(num, dim=0)], dim=1)

    def decode(self, query_points: torch.Tensor, latent: torch.Tensor) -> dict[str, torch.Tensor]:
        """Evaluate the field.

        Parameters
        ----------
        query_points : (B, Q, 3) float, GF frame
        latent : (B, latent_dim) float

        Returns
        -------
        dict
            ``hand_sdf`` (B, Q), ``object_sdf`` (B, Q): GF units; ``part_logits`` (B, Q, 6).
        """
        return self.decoder(query_points, latent)

    def forward(
        self,
        object_points: torch.Tensor,
        hand_points: torch.Tensor,
        query_points: torch.Tensor,
        sample_posterior: bool = True,
    ) -> dict[str, torch.Tensor]:
        """Training pass: encode both clouds, reparameterise, decode.

        Parameters
        ----------
        object_points, hand_points : (B, N, 3) float, GF frame
        query_points : (B, Q, 3) float, GF frame
        sample_posterior : bool
            Draw ``z = mu + exp(log_std) * eps`` (global torch RNG); False uses ``mu``.

        Returns
        -------
        dict
            The :meth:`decode` outputs plus ``mu``, ``log_std`` (B, hand_latent_dim).
        """
        object_code = self.encode_object(object_points)
        mu, log_std = self.hand_encoder(hand_points, object_code)
        z = mu + torch.exp(log_std) * torch.randn_like(mu) if sample_posterior else mu
        out = dict(self.decode(query_points, torch.cat([z, object_code], dim=1)))
        out["mu"] = mu
        out["log_std"] = log_std
        return out
