"""Conditional prior over hand frames (wrist position and orientation) given an object.

Hand-frame grasping fields (``model.decoder.hand_frame``) carry the hand's root frame
explicitly in the decoder latent (:class:`model.nets.decoder.HandFrameHead`). In training
the frame is the true one; to *generate* grasps it has to be drawn from ``p(frame |
object)``, which this small conditional VAE learns: ``q(u | frame, c)`` and a decoder
``frame = g(u, c)`` with ``u ~ N(0, I)`` at inference (``c``: the object code).
"""

from __future__ import annotations

import torch
from torch import nn

from model.nets.decoder import FRAME_DIM, frame_vector, rot6d_columns_to_matrix


def _mlp(n_in: int, hidden: int, n_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_in, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                         nn.Linear(hidden, n_out))


class FramePrior(nn.Module):
    """``p(frame | object code)`` as a conditional VAE over 9-d frame vectors.

    Parameters
    ----------
    object_dim : int
        Object code width.
    latent_dim : int
        Width of ``u`` (16).
    hidden : int
        Width of the two hidden layers of encoder and decoder (256).
    """

    def __init__(self, object_dim: int, latent_dim: int = 16, hidden: int = 256):
        super().__init__()
        self.latent_dim = int(latent_dim)
        self.encoder = _mlp(FRAME_DIM + object_dim, hidden, 2 * self.latent_dim)
        self.decoder = _mlp(self.latent_dim + object_dim, hidden, FRAME_DIM)
        # Sampling distribution of u: N(0, I) until an ex-post fit replaces it
        # (training/expost.py): u = prior_mean + prior_scale_tril @ eps.
        self.register_buffer("prior_mean", torch.zeros(self.latent_dim))
        self.register_buffer("prior_scale_tril", torch.eye(self.latent_dim))

    def encode(self, frame: torch.Tensor, object_code: torch.Tensor
               ) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, 9) frame vectors, (B, object_dim) codes -> mu, log_std (B, latent_dim)."""
        out = self.encoder(torch.cat([frame, object_code], dim=1).float())
        return out[:, : self.latent_dim], out[:, self.latent_dim:] - 3.0

    def decode(self, u: torch.Tensor, object_code: torch.Tensor) -> torch.Tensor:
        """(B, latent_dim), (B, object_dim) -> (B, 9) frame vectors (orthonormal columns)."""
        raw = self.decoder(torch.cat([u, object_code], dim=1).float())
        rot = rot6d_columns_to_matrix(raw[:, 3:9] + raw.new_tensor([1.0, 0, 0, 0, 1.0, 0]))
        return frame_vector(rot, raw[:, :3])

    def sample(self, object_code: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """One frame vector per row of ``object_code``, ``u`` from the sampling prior
        (``N(prior_mean, L L^T)``; ``N(0, I)`` unless fitted ex post)."""
        eps = torch.randn(object_code.shape[0], self.latent_dim, generator=generator)
        u = eps @ self.prior_scale_tril.T.float().cpu() + self.prior_mean.float().cpu()
        return self.decode(u.to(object_code), object_code)
