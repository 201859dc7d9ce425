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

from model.nets.decoder import FRAME_DIM, build_decoder, frame_vector, to_hand_frame
from model.nets.frame_prior import FramePrior
from model.nets.pointnet import HandEncoder, ResnetPointnet

Frame = tuple[torch.Tensor, torch.Tensor]
BANK_KEYS = ("bank_z", "bank_frame", "bank_shape", "bank_axes", "bank_hand", "bank_hand_parts",
             "bank_k", "bank_hand_pose")


class GraspingFieldVAE(nn.Module):
    """Conditional VAE with a grasping-field decoder.

    Parameters
    ----------
    object_dim : int
        Object code width (256).
    hand_latent_dim : int
        Hand latent width (256).
    encoder : mapping
        ``hidden_dim`` (256: point features 512 wide), ``num_blocks`` (5) and
        ``log_std_offset`` (0; see :class:`model.nets.pointnet.HandEncoder`) and the object
        encoder's ``final_activation`` ("relu"; see :class:`model.nets.pointnet.ResnetPointnet`).
    decoder : mapping
        See :func:`model.nets.decoder.build_decoder`; ``hand_frame: true`` makes this a
        hand-frame field (below).
    frame_prior : mapping, optional
        ``latent_dim`` (16) and ``hidden`` (256) of the :class:`FramePrior`.

    Notes
    -----
    Hand-frame fields put the hand's root frame (wrist and orientation, GF frame) into the
    decoder latent, ``[z_hand, frame (9), c]``: the hand encoder reads the hand points in
    that frame, the hand branch evaluates queries in it, and a :class:`FramePrior` learns
    ``p(frame | object)`` to draw it at inference. Training therefore needs the true frame
    (``frame=`` of :meth:`forward`); :meth:`sample_latent` draws it from the prior.
    """

    def __init__(
        self,
        object_dim: int = 256,
        hand_latent_dim: int = 256,
        encoder: Mapping[str, Any] | None = None,
        decoder: Mapping[str, Any] | None = None,
        frame_prior: Mapping[str, Any] | None = None,
    ):
        super().__init__()
        encoder = dict(encoder or {})
        hidden = int(encoder.get("hidden_dim", 256))
        blocks = int(encoder.get("num_blocks", 5))
        self.object_dim = object_dim
        self.hand_latent_dim = hand_latent_dim
        decoder = dict(decoder or {})
        self.has_frame = bool(decoder.pop("hand_frame", False))
        self.frame_dim = FRAME_DIM if self.has_frame else 0
        self.latent_dim = object_dim + hand_latent_dim + self.frame_dim
        self.object_encoder = ResnetPointnet(
            object_dim, hidden, num_blocks=blocks,
            final_activation=str(encoder.get("final_activation", "relu")))
        skeleton = bool(encoder.get("skeleton", False))
        self.hand_encoder = HandEncoder(hand_latent_dim, object_dim, hidden, num_blocks=blocks,
                                        log_std_offset=float(encoder.get("log_std_offset", 0.0)),
                                        skeleton=skeleton)
        self.decoder = build_decoder(self.latent_dim, decoder,
                                     hand_frame=hand_latent_dim if self.has_frame else None)
        if self.has_frame:
            # Sampling distribution of z_hand: N(0, I) until an ex-post fit to the training
            # posteriors replaces it (training/expost.py): z = prior_mean + L @ eps.
            self.register_buffer("prior_mean", torch.zeros(hand_latent_dim))
            self.register_buffer("prior_scale_tril", torch.eye(hand_latent_dim))
            # Optional grasp bank (training/expost.py, ``fit_grasp_bank``; drawn from by
            # model.pipeline.generator.Generator): training grasps' posterior means, wrist
            # frames (about their object cloud's centroid), their objects' shape
            # descriptors and principal axes, and their hands. Empty until fitted.
            self.register_buffer("bank_z", torch.zeros(0, hand_latent_dim))
            self.register_buffer("bank_frame", torch.zeros(0, FRAME_DIM))
            self.register_buffer("bank_shape", torch.zeros(0, 0))
            self.register_buffer("bank_axes", torch.zeros(0, 3, 3))
            self.register_buffer("bank_hand", torch.zeros(0, 0, 3))
            self.register_buffer("bank_hand_parts", torch.zeros(0, dtype=torch.int64))
            self.register_buffer("bank_k", torch.zeros((), dtype=torch.int64))
            # Optional: each bank grasp's finger pose and shape, (K, 45 + 10) (the hand in
            # its wrist frame is the hand model at zero global orientation minus its wrist
            # joint), for the Generator's physics pre-screen of whole stored hands.
            self.register_buffer("bank_hand_pose", torch.zeros(0, 55))
        fp = dict(frame_prior or {})
        self.frame_prior = FramePrior(object_dim, int(fp.get("latent_dim", 16)),
                                      int(fp.get("hidden", 256))) if self.has_frame else None

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> GraspingFieldVAE:
        """Build from a ``model`` config section (``type: gf_vae``)."""
        return cls(
            object_dim=int(cfg.get("object_dim", 256)),
            hand_latent_dim=int(cfg.get("hand_latent_dim", 256)),
            encoder=cfg.get("encoder"),
            decoder=cfg.get("decoder"),
            frame_prior=cfg.get("frame_prior"),
        )

    def load_state_dict(self, state_dict: Mapping[str, Any], strict: bool = True,
                        assign: bool = False) -> Any:
        """As :meth:`torch.nn.Module.load_state_dict`; a state without the sampling-prior
        buffers (saved before an ex-post fit existed) keeps the standard normal prior, one
        without a grasp bank keeps an empty bank; a bank of any size is taken as stored."""
        state = dict(state_dict)
        for key, value in self.state_dict().items():
            if key.endswith(BANK_KEYS + ("prior_mean", "prior_scale_tril")) and key not in state:
                state[key] = value
        if self.has_frame:
            for name in BANK_KEYS:
                if name in state and state[name].shape != getattr(self, name).shape:
                    setattr(self, name, torch.zeros_like(state[name]))
        return super().load_state_dict(state, strict=strict, assign=assign)

    @property
    def has_bank(self) -> bool:
        """Whether a grasp bank is stored (the Generator then draws from it by default)."""
        return bool(self.has_frame and int(self.bank_k) > 0 and len(self.bank_z) > 0)

    def set_bank(self, z: torch.Tensor, frames: torch.Tensor, shapes: torch.Tensor,
                 axes: torch.Tensor, hands: torch.Tensor, hand_parts: torch.Tensor,
                 neighbours: int, hand_pose: torch.Tensor | None = None) -> None:
        """Install a grasp bank (see ``training.expost.fit_grasp_bank``).

        Parameters
        ----------
        z : (K, hand_latent_dim) posterior means of the bank's grasps
        frames : (K, 9) their wrist frames ``frame_vector(R, wrist)``, GF units, with the
            wrist relative to the centroid of their object's cloud
        shapes : (K, D) their objects' shape descriptors
            (:func:`model.geometry.shape.shape_descriptor`, metres)
        axes : (K, 3, 3) their objects' principal axes (columns), object frame
        hands : (K, P, 3) hand vertex subsets in their wrist frames, GF units
        hand_parts : (P,) int64 part labels of those vertices (0 palm, 1 thumb ... 5 little)
        neighbours : int
            Bank grasps of the most similar objects that a draw screens (>= 1).
        hand_pose : (K, 55) float, optional
            Their hands' ``[hand_pose (45), betas (10)]`` (whole stored hands for the
            Generator's physics pre-screen); omitted: none stored.
        """
        if not self.has_frame:
            raise ValueError("a grasp bank is for hand-frame grasping fields")
        k = len(z)
        if (z.shape != (k, self.hand_latent_dim) or frames.shape != (k, FRAME_DIM)
                or shapes.ndim != 2 or len(shapes) != k or axes.shape != (k, 3, 3)
                or hands.ndim != 3 or len(hands) != k or hands.shape[2] != 3
                or hand_parts.shape != (hands.shape[1],)):
            raise ValueError(f"bank shapes z {tuple(z.shape)}, frames {tuple(frames.shape)}, "
                             f"shapes {tuple(shapes.shape)}, axes {tuple(axes.shape)}, hands "
                             f"{tuple(hands.shape)}, parts {tuple(hand_parts.shape)} do not "
                             "fit this network")
        if neighbours < 1:
            raise ValueError(f"neighbours must be >= 1, got {neighbours}")
        if hand_pose is not None and hand_pose.shape != (k, 55):
            raise ValueError(f"bank hand_pose must be ({k}, 55), got {tuple(hand_pose.shape)}")
        self.bank_hand_pose = (torch.zeros(0, 55) if hand_pose is None
                               else hand_pose.detach().float().cpu().clone())
        # Latents and hands in float16 (half the checkpoint bytes; read back as float32).
        self.bank_z = z.detach().cpu().half().clone()
        self.bank_frame = frames.detach().float().cpu().clone()
        self.bank_shape = shapes.detach().float().cpu().clone()
        self.bank_axes = axes.detach().float().cpu().clone()
        self.bank_hand = hands.detach().cpu().half().clone()
        self.bank_hand_parts = hand_parts.detach().cpu().long().clone()
        self.bank_k = torch.tensor(int(neighbours), dtype=torch.int64)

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

    @property
    def reads_skeleton(self) -> bool:
        """Whether the hand encoder also reads the true hand keypoints (``encoder.skeleton``;
        :meth:`encode`, :meth:`posterior_latent` and :meth:`forward` then need ``joints``)."""
        return self.hand_encoder.reads_skeleton

    def encode(
        self, object_points: torch.Tensor, hand_points: torch.Tensor, frame: Frame | None = None,
        joints: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Hand posterior given both point clouds.

        Parameters
        ----------
        object_points, hand_points : (B, N, 3) float, GF frame
        frame : (R (B, 3, 3), wrist (B, 3) GF units)
            The hand's root frame; required by hand-frame fields (the hand points are
            encoded in it), ignored otherwise.
        joints : (B, 21, 3) float, GF frame, optional
            The hand's 21 keypoints (OpenPose order, as the dataset's ``hand_joints``);
            required iff :attr:`reads_skeleton`, ignored otherwise. Moved into the hand
            frame like the points.

        Returns
        -------
        mu, log_std : (B, hand_latent_dim) float each
        """
        return self._encode_hand(hand_points, self.encode_object(object_points), frame, joints)

    def _encode_hand(self, hand_points: torch.Tensor, object_code: torch.Tensor,
                     frame: Frame | None, joints: torch.Tensor | None = None
                     ) -> tuple[torch.Tensor, torch.Tensor]:
        if not self.reads_skeleton:
            joints = None  # ignored (the hand encoder refuses a missing one when it reads it)
        if self.has_frame:
            if frame is None:
                raise ValueError("a hand-frame field needs the hand frame (R, wrist) to encode")
            hand_points = to_hand_frame(hand_points, frame[0], frame[1])
            if joints is not None:
                joints = to_hand_frame(joints, frame[0], frame[1])
        return self.hand_encoder(hand_points, object_code, joints)

    def posterior_latent(self, object_points: torch.Tensor, hand_points: torch.Tensor,
                         frame: Frame | None = None,
                         joints: torch.Tensor | None = None) -> torch.Tensor:
        """Decoder latent of the posterior mean (reconstruction of a known grasp).

        Same inputs as :meth:`encode`; returns (B, latent_dim).
        """
        code = self.encode_object(object_points)
        mu, _ = self._encode_hand(hand_points, code, frame, joints)
        return self._latent(mu, code, frame)

    def _latent(self, z: torch.Tensor, code: torch.Tensor, frame: Frame | None) -> torch.Tensor:
        parts = [z]
        if self.has_frame:
            assert frame is not None
            parts.append(frame_vector(frame[0], frame[1]).to(z))
        return torch.cat(parts + [code], dim=1)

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
            columns ``[z_hand, object_code]`` (hand-frame fields: ``[z_hand, frame,
            object_code]`` with the frame drawn from the :class:`FramePrior`, and ``z_hand``
            from the sampling prior ``N(prior_mean, L L^T)``: ``N(0, I)`` unless fitted ex
            post, see ``training/expost.py``).
        """
        gen = torch.Generator(device="cpu").manual_seed(int(seed))
        b = object_code.shape[0]
        z = torch.randn(b * num, self.hand_latent_dim, generator=gen, dtype=torch.float32)
        if self.has_frame:
            z = z @ self.prior_scale_tril.T.float().cpu() + self.prior_mean.float().cpu()
        z = z.to(device=object_code.device, dtype=object_code.dtype)
        codes = object_code.repeat_interleave(num, dim=0)
        if self.frame_prior is None:
            return torch.cat([z, codes], dim=1)
        frame = self.frame_prior.sample(codes, gen).to(z)
        return torch.cat([z, frame, codes], dim=1)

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
        frame: Frame | None = None,
        joints: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """Training pass: encode both clouds, reparameterise, decode.

        Parameters
        ----------
        object_points, hand_points : (B, N, 3) float, GF frame
        query_points : (B, Q, 3) float, GF frame
        sample_posterior : bool
            Draw ``z = mu + exp(log_std) * eps`` (global torch RNG); False uses ``mu``.
        frame : (R (B, 3, 3), wrist (B, 3) GF units), optional
            The true hand frame; required by hand-frame fields.
        joints : (B, 21, 3) float, GF frame, optional
            The true keypoints; required iff :attr:`reads_skeleton`.

        Returns
        -------
        dict
            The :meth:`decode` outputs plus ``mu``, ``log_std`` (B, hand_latent_dim);
            hand-frame fields also ``frame_rotation`` (B, 3, 3), ``frame_wrist`` (B, 3):
            the frame prior's reconstruction of the true frame, and its posterior
            ``frame_mu``, ``frame_log_std``.
        """
        object_code = self.encode_object(object_points)
        mu, log_std = self._encode_hand(hand_points, object_code, frame, joints)
        z = mu + torch.exp(log_std) * torch.randn_like(mu) if sample_posterior else mu
        out = dict(self.decode(query_points, self._latent(z, object_code, frame)))
        out["mu"] = mu
        out["log_std"] = log_std
        if self.frame_prior is not None:
            assert frame is not None
            fmu, fls = self.frame_prior.encode(frame_vector(frame[0], frame[1]), object_code)
            u = fmu + torch.exp(fls) * torch.randn_like(fmu) if sample_posterior else fmu
            rec = self.frame_prior.decode(u, object_code)
            out["frame_rotation"] = torch.stack([rec[:, 3:6], rec[:, 6:9],
                                                 torch.cross(rec[:, 3:6], rec[:, 6:9], dim=-1)],
                                                dim=-1)
            out["frame_wrist"] = rec[:, :3]
            out["frame_mu"], out["frame_log_std"] = fmu, fls
        return out
