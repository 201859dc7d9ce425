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
BANK_KEYS = ("bank_code", "bank_z", "bank_frame", "bank_k", "bank_hand", "bank_hand_parts",
             "bank_hand_source")
SAMPLERS = ("auto", "bank", "gaussian")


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
        ``log_std_offset`` (0; see :class:`model.nets.pointnet.HandEncoder`).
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
        self.object_encoder = ResnetPointnet(object_dim, hidden, num_blocks=blocks)
        self.hand_encoder = HandEncoder(hand_latent_dim, object_dim, hidden, num_blocks=blocks,
                                        log_std_offset=float(encoder.get("log_std_offset", 0.0)))
        self.decoder = build_decoder(self.latent_dim, decoder,
                                     hand_frame=hand_latent_dim if self.has_frame else None)
        if self.has_frame:
            # Sampling distribution of z_hand: N(0, I) until an ex-post fit to the training
            # posteriors replaces it (training/expost.py): z = prior_mean + L @ eps.
            self.register_buffer("prior_mean", torch.zeros(hand_latent_dim))
            self.register_buffer("prior_scale_tril", torch.eye(hand_latent_dim))
            # Optional grasp bank (training/expost.py, ``fit_grasp_bank``): posterior means
            # of training grasps with their object codes and wrist frames. Empty (K = 0)
            # until fitted; ``bank_k`` > 0 makes :meth:`sample_latent` draw from it.
            self.register_buffer("bank_code", torch.zeros(0, object_dim))
            self.register_buffer("bank_z", torch.zeros(0, hand_latent_dim))
            self.register_buffer("bank_frame", torch.zeros(0, FRAME_DIM))
            self.register_buffer("bank_k", torch.zeros((), dtype=torch.int64))
            self.register_buffer("bank_hand", torch.zeros(0, 0, 3))
            self.register_buffer("bank_hand_parts", torch.zeros(0, dtype=torch.int64))
            self.register_buffer("bank_hand_source", torch.zeros(0, dtype=torch.int64))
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
        """Whether :meth:`sample_latent` draws from a fitted grasp bank by default."""
        return bool(self.has_frame and int(self.bank_k) > 0 and len(self.bank_z) > 0)

    def set_bank(self, codes: torch.Tensor, z: torch.Tensor, frames: torch.Tensor,
                 neighbours: int, hands: torch.Tensor | None = None,
                 hand_parts: torch.Tensor | None = None,
                 hand_source: torch.Tensor | None = None) -> None:
        """Install a grasp bank (see :meth:`sample_latent`).

        Parameters
        ----------
        codes : (K, object_dim) object codes of the bank's grasps
        z : (K, hand_latent_dim) their posterior means
        frames : (K, 9) their wrist frames, ``frame_vector(R, wrist)`` (GF units)
        neighbours : int
            A draw picks uniformly among this many bank grasps nearest to the object
            code (0 disables the bank).
        hands : (G, P, 3), optional
            Hand vertex subsets in their wrist frames (GF units), one per distinct grasp.
        hand_parts : (P,) int64, optional
            Their part labels (0 palm, 1 thumb ... 5 little).
        hand_source : (K,) int64, optional
            Row of ``hands`` of each bank grasp (rotated copies share their hand).
        """
        if not self.has_frame:
            raise ValueError("a grasp bank is for hand-frame grasping fields")
        k = len(z)
        if codes.shape != (k, self.object_dim) or z.shape != (k, self.hand_latent_dim) \
                or frames.shape != (k, FRAME_DIM):
            raise ValueError(f"bank shapes {tuple(codes.shape)}, {tuple(z.shape)}, "
                             f"{tuple(frames.shape)} do not fit this network")
        if neighbours < 0:
            raise ValueError(f"neighbours must be >= 0, got {neighbours}")
        if hands is None:
            hands, hand_parts, hand_source = torch.zeros(0, 0, 3), None, None
        hand_parts = torch.zeros(hands.shape[1], dtype=torch.int64) if hand_parts is None \
            else hand_parts
        hand_source = torch.zeros(k if len(hands) else 0, dtype=torch.int64) \
            if hand_source is None else hand_source
        if len(hands) and (hands.shape[2:] != (3,) or hand_parts.shape != (hands.shape[1],)
                           or hand_source.shape != (k,) or int(hand_source.max()) >= len(hands)
                           or int(hand_source.min()) < 0):
            raise ValueError(f"bank hands {tuple(hands.shape)}, parts "
                             f"{tuple(hand_parts.shape)}, source {tuple(hand_source.shape)} "
                             f"do not fit {k} grasps")
        # Codes and latents in float16 (half the checkpoint bytes; the nearest-code search
        # and the decoder read them as float32), frames in float32.
        self.bank_code = codes.detach().cpu().half().clone()
        self.bank_z = z.detach().cpu().half().clone()
        self.bank_frame = frames.detach().float().cpu().clone()
        self.bank_k = torch.tensor(int(neighbours), dtype=torch.int64)
        self.bank_hand = hands.detach().cpu().half().clone()
        self.bank_hand_parts = hand_parts.detach().cpu().long().clone()
        self.bank_hand_source = hand_source.detach().cpu().long().clone()

    def bank_hand_points(self, index: torch.Tensor) -> torch.Tensor | None:
        """Hand vertex subsets of bank grasps ``index`` (N,) in their wrist frames, (N, P, 3)
        GF units (labels: ``bank_hand_parts``); None when the bank stores no hands."""
        if not len(self.bank_hand):
            return None
        return self.bank_hand.float()[self.bank_hand_source[index.reshape(-1).cpu()]]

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
        self, object_points: torch.Tensor, hand_points: torch.Tensor, frame: Frame | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Hand posterior given both point clouds.

        Parameters
        ----------
        object_points, hand_points : (B, N, 3) float, GF frame
        frame : (R (B, 3, 3), wrist (B, 3) GF units)
            The hand's root frame; required by hand-frame fields (the hand points are
            encoded in it), ignored otherwise.

        Returns
        -------
        mu, log_std : (B, hand_latent_dim) float each
        """
        return self._encode_hand(hand_points, self.encode_object(object_points), frame)

    def _encode_hand(self, hand_points: torch.Tensor, object_code: torch.Tensor,
                     frame: Frame | None) -> tuple[torch.Tensor, torch.Tensor]:
        if self.has_frame:
            if frame is None:
                raise ValueError("a hand-frame field needs the hand frame (R, wrist) to encode")
            hand_points = to_hand_frame(hand_points, frame[0], frame[1])
        return self.hand_encoder(hand_points, object_code)

    def posterior_latent(self, object_points: torch.Tensor, hand_points: torch.Tensor,
                         frame: Frame | None = None) -> torch.Tensor:
        """Decoder latent of the posterior mean (reconstruction of a known grasp).

        Same inputs as :meth:`encode`; returns (B, latent_dim).
        """
        code = self.encode_object(object_points)
        mu, _ = self._encode_hand(hand_points, code, frame)
        return self._latent(mu, code, frame)

    def _latent(self, z: torch.Tensor, code: torch.Tensor, frame: Frame | None) -> torch.Tensor:
        parts = [z]
        if self.has_frame:
            assert frame is not None
            parts.append(frame_vector(frame[0], frame[1]).to(z))
        return torch.cat(parts + [code], dim=1)

    def sample_latent(self, object_code: torch.Tensor, num: int, seed: int,
                      sampler: str = "auto") -> torch.Tensor:
        """Decoder latents with the hand part drawn from the prior N(0, I).

        Parameters
        ----------
        object_code : (B, object_dim) float
        num : int
            Samples per object.
        seed : int
            Seeds a private ``torch.Generator`` (CPU), so the same seed gives the same
            latents whatever the global RNG state.
        sampler : {"auto", "bank", "gaussian"}
            Hand-frame fields with a grasp bank (``auto`` or ``bank``): each latent takes
            ``z_hand`` and the wrist frame of a bank grasp drawn uniformly among the
            ``bank_k`` whose object codes are nearest (Euclidean) to ``object_code``; the
            object code stays the caller's. ``gaussian`` (and ``auto`` without a bank):
            the Gaussian priors below.

        Returns
        -------
        (B * num, latent_dim) float
            Object-major: rows ``i * num ... (i + 1) * num - 1`` belong to object ``i``;
            columns ``[z_hand, object_code]`` (hand-frame fields: ``[z_hand, frame,
            object_code]`` with the frame drawn from the :class:`FramePrior`, and ``z_hand``
            from the sampling prior ``N(prior_mean, L L^T)``: ``N(0, I)`` unless fitted ex
            post, see ``training/expost.py``).
        """
        if sampler not in SAMPLERS:
            raise ValueError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")
        if sampler == "bank" and not self.has_bank:
            raise ValueError("this checkpoint has no grasp bank (graspfield fit-prior --bank)")
        gen = torch.Generator(device="cpu").manual_seed(int(seed))
        b = object_code.shape[0]
        if sampler != "gaussian" and self.has_bank:
            return self._bank_latent(object_code, num, gen)
        z = torch.randn(b * num, self.hand_latent_dim, generator=gen, dtype=torch.float32)
        if self.has_frame:
            z = z @ self.prior_scale_tril.T.float().cpu() + self.prior_mean.float().cpu()
        z = z.to(device=object_code.device, dtype=object_code.dtype)
        codes = object_code.repeat_interleave(num, dim=0)
        if self.frame_prior is None:
            return torch.cat([z, codes], dim=1)
        frame = self.frame_prior.sample(codes, gen).to(z)
        return torch.cat([z, frame, codes], dim=1)

    def bank_neighbours(self, object_code: torch.Tensor, k: int | None = None) -> torch.Tensor:
        """Indices of the ``k`` (default ``bank_k``) bank grasps whose object codes are
        nearest to each row of ``object_code`` (B, object_dim), nearest first: (B, k)."""
        if not self.has_bank:
            raise ValueError("this checkpoint has no grasp bank (graspfield fit-prior --bank)")
        k = min(int(self.bank_k) if k is None else int(k), len(self.bank_code))
        codes = object_code.detach().float().cpu()
        return torch.cdist(codes, self.bank_code.float().cpu()).topk(k, largest=False).indices

    def bank_latent(self, object_code: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
        """Decoder latents of bank grasps ``index`` (N,) with ``object_code`` (1 or N,
        object_dim): ``[bank z, bank frame, object_code]``, (N, latent_dim)."""
        idx = index.reshape(-1).cpu()
        codes = object_code.detach().float().cpu().expand(len(idx), -1)
        out = torch.cat([self.bank_z.float().cpu()[idx], self.bank_frame.float().cpu()[idx],
                         codes], dim=1)
        return out.to(device=object_code.device, dtype=object_code.dtype)

    def _bank_latent(self, object_code: torch.Tensor, num: int, gen: torch.Generator
                     ) -> torch.Tensor:
        near = self.bank_neighbours(object_code)
        pick = torch.randint(near.shape[1], (near.shape[0], num), generator=gen)
        idx = torch.gather(near, 1, pick)
        return torch.cat([self.bank_latent(object_code[[i]], idx[i])
                          for i in range(len(idx))])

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

        Returns
        -------
        dict
            The :meth:`decode` outputs plus ``mu``, ``log_std`` (B, hand_latent_dim);
            hand-frame fields also ``frame_rotation`` (B, 3, 3), ``frame_wrist`` (B, 3):
            the frame prior's reconstruction of the true frame, and its posterior
            ``frame_mu``, ``frame_log_std``.
        """
        object_code = self.encode_object(object_points)
        mu, log_std = self._encode_hand(hand_points, object_code, frame)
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
