"""Point-cloud encoders: Occupancy Networks' ResNet-PointNet and the conditioned hand encoder.

Both take points in the GF frame (metres × ``GF_SCALE``), shape ``(B, N, 3)``, and are
permutation invariant (max pooling). Layout follows the paper appendix (Fig. "encoder
architecture") and Mescheder et al. 2019: ``fc_pos`` maps each point to ``2 * hidden``
features, five ``ResnetBlockFC`` blocks each followed by a max-pool whose result is
concatenated back to every point feature, a final max-pool and ``fc_c``.
"""

from __future__ import annotations

import torch
from torch import nn

FINAL_ACTIVATIONS = ("relu", "leaky_relu")
LEAKY_SLOPE = 0.1
NUM_SKELETON_JOINTS = 21
SKELETON_HIDDEN = 256


class ResnetBlockFC(nn.Module):
    """Fully connected residual block (pre-activation), as in Occupancy Networks.

    Parameters
    ----------
    size_in : int
        Input feature width.
    size_out : int, optional
        Output width (default ``size_in``).
    size_h : int, optional
        Hidden width (default ``min(size_in, size_out)``).
    """

    def __init__(self, size_in: int, size_out: int | None = None, size_h: int | None = None):
        super().__init__()
        size_out = size_in if size_out is None else size_out
        size_h = min(size_in, size_out) if size_h is None else size_h
        self.fc_0 = nn.Linear(size_in, size_h)
        self.fc_1 = nn.Linear(size_h, size_out)
        self.actvn = nn.ReLU()
        self.shortcut = None if size_in == size_out else nn.Linear(size_in, size_out, bias=False)
        # Zero-init of the residual branch: each block starts as (a projection of) identity.
        nn.init.zeros_(self.fc_1.weight)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Apply the block to ``x`` of shape ``(..., size_in)``; returns ``(..., size_out)``."""
        net = self.fc_0(self.actvn(x))
        dx = self.fc_1(self.actvn(net))
        x_s = x if self.shortcut is None else self.shortcut(x)
        return x_s + dx


class ResnetPointnet(nn.Module):
    """ResNet-PointNet encoder, optionally conditioned on a code.

    Parameters
    ----------
    c_dim : int
        Output code width (the object code is 256 in the paper).
    hidden_dim : int
        Block width; point features are ``2 * hidden_dim`` wide (512 in the paper).
    cond_dim : int
        Width of a conditioning code concatenated to every point feature after the first
        layer (0: unconditioned). ``fc_pos`` then outputs ``2 * hidden_dim - cond_dim`` so
        the blocks see the same width either way (paper: 256 point + 256 object code).
    num_blocks : int
        Number of residual blocks (5 in the paper).
    dim : int
        Point dimension (3).
    final_activation : str
        Activation of the pooled features before ``fc_c``: "relu" (Occupancy Networks,
        the paper) or "leaky_relu" (slope 0.1). With "relu" the encoder can die: once
        every pooled feature is <= 0 the code is ``fc_c``'s bias for every cloud and no
        gradient reaches the encoder again (gf-grasp-v1 v1.3's object encoder, found in
        session 9). "leaky_relu" keeps a gradient through negative features.
    """

    def __init__(
        self,
        c_dim: int = 256,
        hidden_dim: int = 256,
        cond_dim: int = 0,
        num_blocks: int = 5,
        dim: int = 3,
        final_activation: str = "relu",
    ):
        super().__init__()
        if final_activation not in FINAL_ACTIVATIONS:
            raise ValueError(f"final_activation must be one of {FINAL_ACTIVATIONS}, "
                             f"got {final_activation!r}")
        if cond_dim >= 2 * hidden_dim:
            raise ValueError(f"cond_dim {cond_dim} must be < 2 * hidden_dim = {2 * hidden_dim}")
        self.c_dim = c_dim
        self.cond_dim = cond_dim
        self.fc_pos = nn.Linear(dim, 2 * hidden_dim - cond_dim)
        self.blocks = nn.ModuleList(
            [ResnetBlockFC(2 * hidden_dim, hidden_dim) for _ in range(num_blocks)]
        )
        self.fc_c = nn.Linear(hidden_dim, c_dim)
        self.final_activation = final_activation
        self.actvn: nn.Module = (nn.ReLU() if final_activation == "relu"
                                 else nn.LeakyReLU(LEAKY_SLOPE))

    def forward(self, points: torch.Tensor, cond: torch.Tensor | None = None) -> torch.Tensor:
        """Encode a point cloud.

        Parameters
        ----------
        points : (B, N, 3) float, GF frame
        cond : (B, cond_dim) float, optional
            Conditioning code (required iff ``cond_dim > 0``).

        Returns
        -------
        (B, c_dim) float
        """
        net = self.fc_pos(points)
        if self.cond_dim:
            if cond is None:
                raise ValueError("this encoder is conditioned: pass cond of shape (B, cond_dim)")
            net = torch.cat([net, cond[:, None, :].expand(-1, net.shape[1], -1)], dim=2)
        for i, block in enumerate(self.blocks):
            net = block(net)
            if i < len(self.blocks) - 1:
                pooled = net.max(dim=1, keepdim=True).values.expand_as(net)
                net = torch.cat([net, pooled], dim=2)
        net = net.max(dim=1).values
        return self.fc_c(self.actvn(net))


class HandEncoder(nn.Module):
    """Hand point-cloud encoder conditioned on the object code; a diagonal Gaussian posterior.

    Parameters
    ----------
    latent_dim : int
        Width of the hand latent ``z_hand`` (256 in the paper).
    object_dim : int
        Width of the object code it is conditioned on.
    hidden_dim, num_blocks : int
        As in :class:`ResnetPointnet`.
    log_std_offset : float
        Added to the raw log-std output. 0 starts the posterior at std ≈ 1, whose noise
        hides ``mu`` from the decoder for the first hundreds of steps; −3 (std ≈ 0.05)
        lets a short run use the latent from the start (measured: docs/MODEL_CARD.md).
    skeleton : bool
        Also read the true hand skeleton (the 21 keypoints, in the frame of the points),
        as GrabNet's encoder reads the MANO parameters next to the object: an MLP of the
        63 coordinates whose output is added to the point-cloud encoder's. Its last layer
        starts at zero, so a network warm-started from one without it computes the same
        posterior at step 0. Off in the paper (point cloud only).
    """

    def __init__(self, latent_dim: int, object_dim: int, hidden_dim: int, num_blocks: int = 5,
                 log_std_offset: float = 0.0, skeleton: bool = False):
        super().__init__()
        self.latent_dim = latent_dim
        self.log_std_offset = float(log_std_offset)
        self.net = ResnetPointnet(
            c_dim=2 * latent_dim, hidden_dim=hidden_dim, cond_dim=object_dim, num_blocks=num_blocks
        )
        self.skeleton_net: nn.Module | None = None
        if skeleton:
            # Leaky: with ReLUs the whole second layer died within 2,000 steps of the first
            # run (session 13: 0 of 256 units alive, a constant output, so no skeleton
            # information reached the latent), as the object encoder's last ReLU did in v1.3.
            self.skeleton_net = nn.Sequential(
                nn.Linear(3 * NUM_SKELETON_JOINTS, SKELETON_HIDDEN), nn.LeakyReLU(LEAKY_SLOPE),
                nn.Linear(SKELETON_HIDDEN, SKELETON_HIDDEN), nn.LeakyReLU(LEAKY_SLOPE),
                nn.Linear(SKELETON_HIDDEN, 2 * latent_dim))
            self._zero_skeleton_output()

    def _zero_skeleton_output(self) -> None:
        assert self.skeleton_net is not None
        last = self.skeleton_net[-1]
        nn.init.zeros_(last.weight)
        nn.init.zeros_(last.bias)

    def reset_skeleton(self) -> None:
        """Re-initialise the skeleton MLP (global torch RNG) with its last layer at zero,
        so the posterior is the point-cloud encoder's alone again: a restart for an MLP
        whose units died. Needs ``skeleton``."""
        if self.skeleton_net is None:
            raise ValueError("this hand encoder has no skeleton MLP (encoder.skeleton: false)")
        for layer in self.skeleton_net:
            if isinstance(layer, nn.Linear):
                layer.reset_parameters()
        self._zero_skeleton_output()

    @property
    def reads_skeleton(self) -> bool:
        """Whether :meth:`forward` needs ``joints``."""
        return self.skeleton_net is not None

    def forward(
        self, hand_points: torch.Tensor, object_code: torch.Tensor,
        joints: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Posterior parameters.

        Parameters
        ----------
        hand_points : (B, N, 3) float, GF frame
        object_code : (B, object_dim) float
        joints : (B, 21, 3) float, optional
            The hand's keypoints in the frame of ``hand_points`` (GF units); required
            iff the encoder was built with ``skeleton``, ignored otherwise.

        Returns
        -------
        mu, log_std : (B, latent_dim) float each
        """
        out = self.net(hand_points, object_code)
        if self.skeleton_net is not None:
            if joints is None:
                raise ValueError("this hand encoder also reads the hand skeleton "
                                 "(encoder.skeleton): pass joints of shape "
                                 f"(B, {NUM_SKELETON_JOINTS}, 3)")
            if joints.shape != (hand_points.shape[0], NUM_SKELETON_JOINTS, 3):
                raise ValueError(f"joints must be (B, {NUM_SKELETON_JOINTS}, 3) with B = "
                                 f"{hand_points.shape[0]}, got {tuple(joints.shape)}")
            out = out + self.skeleton_net(joints.reshape(joints.shape[0], -1).to(out.dtype))
        return out[:, : self.latent_dim], out[:, self.latent_dim :] + self.log_std_offset
