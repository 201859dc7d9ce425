"""DeepSDF-style grasping-field decoders.

A decoder maps a query point in the GF frame and a latent code to the signed distances
to the hand and to the object surfaces (GF units, i.e. metres × ``GF_SCALE``; negative
inside) and to 6 hand-part logits (0 palm, 1 thumb, 2 index, 3 middle, 4 ring, 5 little).

Architecture (paper appendix, official ``CombinedDecoder``): ``num_layers`` (8) hidden FC
layers of ``width`` (512), each followed by ReLU and dropout (0.2) and weight-normalised;
the input ``[latent, xyz]`` is concatenated again to the input of layer ``skip_layer`` (4).
Layer ``skip_layer - 1`` outputs ``skip_width - (latent_dim + 3)`` units so that the
re-injected input is ``skip_width`` wide (paper: 1024 − 515 = 509; ``skip_width`` defaults
to ``2 * width`` as in the official spec, which also gives the appendix's 253 for a 256-d
image latent with width 256). Two linear heads read the last hidden features: the SDF head
(followed by ``sdf_scale * tanh``) and the part head (logits).

``sdf_scale`` (GF units, default 0.1 = 3.3 cm metric) sets the tanh range; it must exceed
the loss clamp δ (1 cm metric = 0.03 GF units) so that the clamped range is reachable
while the output stays nearly linear inside it (tanh(0.3) ≈ 0.29).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from torch import nn
from torch.nn.utils.parametrizations import weight_norm as _weight_norm

NUM_PARTS = 6
# The hand model's 21 keypoints (``model.hand.KEYPOINT_NAMES``, OpenPose order: wrist, then
# thumb, index, middle, ring, little, each base to tip) as 20 bone segments (parent, child),
# four per finger from the wrist: the skeleton-aware part head's features.
NUM_JOINTS = 21
BONES = tuple((0 if k == 0 else 1 + 4 * f + k - 1, 1 + 4 * f + k)
              for f in range(5) for k in range(4))
# Bone distances enter the part head multiplied by this (GF units -> ~ unit scale).
BONE_FEATURE_SCALE = 10.0


def bone_distances(points: torch.Tensor, joints: torch.Tensor) -> torch.Tensor:
    """Distance of every point to every bone segment of a skeleton.

    Parameters
    ----------
    points : (B, Q, 3) float, GF units, in the frame of ``joints``
    joints : (B, 21, 3) float, GF units (keypoint order of :data:`BONES`)

    Returns
    -------
    (B, Q, 20) float, GF units, the segments in :data:`BONES` order
    """
    a = joints[:, [i for i, _ in BONES]]
    ab = joints[:, [j for _, j in BONES]] - a  # (B, 20, 3)
    ap = points[:, :, None, :] - a[:, None]  # (B, Q, 20, 3)
    t = ((ap * ab[:, None]).sum(-1) / (ab * ab).sum(-1).clamp_min(1e-8)[:, None]).clamp(0, 1)
    return (ap - t[..., None] * ab[:, None]).norm(dim=-1)


class SDFDecoder(nn.Module):
    """One decoder branch: ``num_sdf`` tanh SDF outputs and an optional part head.

    Parameters
    ----------
    latent_dim : int
        Latent code width (512 for the grasp VAE: ``[z_hand, z_object]``).
    width : int
        Hidden width (512 in the paper).
    num_layers : int
        Hidden FC layers (8).
    skip_layer : int
        Index of the layer whose input gets ``[latent, xyz]`` concatenated again (4);
        0 or ≥ ``num_layers`` disables re-injection.
    skip_width : int, optional
        Input width of ``skip_layer`` (default ``2 * width``).
    dropout : float
        Dropout probability after every hidden layer (0.2).
    use_weight_norm : bool
        Weight-normalise the hidden layers.
    num_sdf : int
        Number of SDF outputs (2: hand, object; 1 for a two-branch half).
    num_parts : int
        Part classes (6); 0 disables the part head.
    sdf_scale : float
        Output range of the SDFs in GF units: ``sdf = sdf_scale * tanh(raw)``.
    part_hidden : int
        0: the part head is one linear layer on the last hidden features (the paper's);
        > 0: a ``Linear(width, part_hidden) → ReLU → Linear(part_hidden, num_parts)`` MLP.
    part_joints : bool
        Skeleton-aware part head: a joint head regresses the 21 hand joints from the latent
        (in the frame of the last point set: the hand frame when there is one), and the
        part MLP reads the query's distances to the 20 bones next to the hidden features.
    """

    def __init__(
        self,
        latent_dim: int,
        width: int = 512,
        num_layers: int = 8,
        skip_layer: int = 4,
        skip_width: int | None = None,
        dropout: float = 0.2,
        use_weight_norm: bool = True,
        num_sdf: int = 2,
        num_parts: int = NUM_PARTS,
        sdf_scale: float = 0.1,
        xyz_scale: float = 1.0,
        fourier_bands: int = 0,
        point_sets: int = 1,
        part_hidden: int = 0,
        part_joints: bool = False,
    ):
        super().__init__()
        # ``point_sets`` 3-vectors per query (e.g. the GF-frame point and the same point in
        # the predicted hand frame), each encoded alike and concatenated.
        self.point_sets = int(point_sets)
        # Optional Fourier features of the (scaled) query point: [x, sin(2^k pi x),
        # cos(2^k pi x)] for k < fourier_bands; 0 keeps the paper's plain xyz input.
        self.fourier_bands = int(fourier_bands)
        # Query coordinates are multiplied by ``xyz_scale`` before entering the MLP:
        # GF coordinates (~±0.3 around a grasp) are small next to the latent's
        # entries, and a larger input scale lets thin parts (fingers) be fitted in
        # far fewer steps (measured: CPU preset, see docs/MODEL_CARD.md).
        self.xyz_scale = float(xyz_scale)
        self.xyz_dim = self.point_sets * (3 + 6 * self.fourier_bands)
        in_dim = latent_dim + self.xyz_dim
        skip_width = 2 * width if skip_width is None else skip_width
        self.skip_layer = skip_layer if 0 < skip_layer < num_layers else -1
        if self.skip_layer > 0 and skip_width - in_dim <= 0:
            raise ValueError(f"skip_width {skip_width} must exceed latent + xyz dims = {in_dim}")
        self.sdf_scale = float(sdf_scale)
        self.dropout = nn.Dropout(dropout)
        self.actvn = nn.ReLU()
        layers = []
        for i in range(num_layers):
            fan_in = in_dim if i == 0 else (skip_width if i == self.skip_layer else width)
            fan_out = skip_width - in_dim if i + 1 == self.skip_layer else width
            lin = nn.Linear(fan_in, fan_out)
            layers.append(_weight_norm(lin) if use_weight_norm else lin)
        self.layers = nn.ModuleList(layers)
        self.sdf_head = nn.Linear(width, num_sdf)
        self.part_head: nn.Module | None = None
        self.joint_head: nn.Module | None = None
        if num_parts > 0:
            extra = len(BONES) if part_joints else 0
            if part_joints:
                part_hidden = part_hidden if part_hidden > 0 else 128
                self.joint_head = nn.Sequential(
                    nn.Linear(latent_dim, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(),
                    nn.Linear(256, 3 * NUM_JOINTS))
            self.part_head = (nn.Linear(width, num_parts) if part_hidden <= 0 else nn.Sequential(
                nn.Linear(width + extra, part_hidden), nn.ReLU(),
                nn.Linear(part_hidden, num_parts)))

    def predict_joints(self, latent: torch.Tensor) -> torch.Tensor:
        """(B, latent_dim) -> (B, 21, 3) hand joints, GF units, in the frame of the last
        point set (the hand frame with ``point_sets`` 2). Needs ``part_joints``."""
        assert self.joint_head is not None
        return self.joint_head(latent).reshape(latent.shape[0], NUM_JOINTS, 3)

    def part_logits(self, hidden: torch.Tensor, points: torch.Tensor,
                    joints: torch.Tensor | None) -> torch.Tensor:
        """Part head on ``hidden`` (B*Q, width) features of ``points`` (B, Q, 3 *
        point_sets), with ``joints`` (B, 21, 3) for the skeleton-aware head -> (B*Q, 6)."""
        assert self.part_head is not None
        if self.joint_head is None:
            return self.part_head(hidden)
        assert joints is not None
        bones = bone_distances(points[..., -3:].float(), joints.float())
        bones = (BONE_FEATURE_SCALE * bones).reshape(hidden.shape[0], -1).to(hidden.dtype)
        return self.part_head(torch.cat([hidden, bones], dim=1))

    def encode_points(self, query_points: torch.Tensor) -> torch.Tensor:
        """(..., 3 * point_sets) GF points -> (..., xyz_dim) decoder input features."""
        xyz = query_points * self.xyz_scale
        if self.fourier_bands == 0:
            return xyz
        sets = xyz.reshape(*xyz.shape[:-1], self.point_sets, 3)
        freqs = (2.0 ** torch.arange(self.fourier_bands, dtype=xyz.dtype, device=xyz.device)
                 ) * torch.pi
        angles = (sets[..., None, :] * freqs[:, None]).flatten(-2)
        feats = torch.cat([sets, torch.sin(angles), torch.cos(angles)], dim=-1)
        return feats.flatten(-2)

    def forward(
        self, query_points: torch.Tensor, latent: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Evaluate the branch.

        Parameters
        ----------
        query_points : (B, Q, 3 * point_sets) float, GF frame (GF units)
        latent : (B, latent_dim) float

        Returns
        -------
        sdf : (B, Q, num_sdf) float, GF units, in ``(-sdf_scale, sdf_scale)``
        part_logits : (B, Q, num_parts) float or None
        """
        b, q, _ = query_points.shape
        xyz = self.encode_points(query_points)
        inp = torch.cat([latent[:, None, :].expand(-1, q, -1), xyz], dim=2)
        inp = inp.reshape(b * q, -1)
        x = inp
        for i, layer in enumerate(self.layers):
            if i == self.skip_layer:
                x = torch.cat([x, inp], dim=1)
            x = self.dropout(self.actvn(layer(x)))
        sdf = self.sdf_scale * torch.tanh(self.sdf_head(x))
        parts = None
        if self.part_head is not None:
            joints = self.predict_joints(latent) if self.joint_head is not None else None
            parts = self.part_logits(x, query_points, joints).reshape(b, q, -1)
        return sdf.reshape(b, q, -1), parts


class HandFrameHead(nn.Module):
    """Reads the hand's wrist frame from 9 entries of the decoder latent (no parameters).

    The frame is the hand model's root frame: ``x_gf = R @ x_local + p`` with ``R`` the
    global orientation and ``p`` the wrist joint, both in the GF frame. The latent holds
    it as ``[p (3, GF units), first two columns of R (6)]`` at ``offset`` (see
    :func:`frame_vector`); :meth:`forward` turns it back into ``(R, p)`` by Gram–Schmidt.
    Decoders with ``hand_frame`` evaluate the hand SDF at ``x_local = R^T (x_gf - p)`` as
    well as at ``x_gf``, so the hand branch sees every hand in one canonical space and
    only has to learn articulation and shape, not every placement around every object
    (measured: docs/MODEL_CARD.md).

    Parameters
    ----------
    offset : int
        Index of the frame's first entry in the latent.
    """

    def __init__(self, offset: int):
        super().__init__()
        self.offset = int(offset)

    def forward(self, latent: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """latent (B, latent_dim) -> rotation (B, 3, 3), wrist (B, 3) GF units."""
        f = latent[:, self.offset:self.offset + FRAME_DIM].float()
        return rot6d_columns_to_matrix(f[:, 3:9]), f[:, :3]


FRAME_DIM = 9
"""Width of a hand frame as a vector: wrist (3) and two rotation columns (6)."""


def rot6d_columns_to_matrix(rot6d: torch.Tensor) -> torch.Tensor:
    """(B, 6) two (unnormalised) rotation columns -> (B, 3, 3) rotation by Gram–Schmidt."""
    a1, a2 = rot6d[:, :3], rot6d[:, 3:6]
    b1 = nn.functional.normalize(a1, dim=-1)
    b2 = nn.functional.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1)
    return torch.stack([b1, b2, torch.cross(b1, b2, dim=-1)], dim=-1)


def frame_vector(rotation: torch.Tensor, wrist: torch.Tensor) -> torch.Tensor:
    """(R (B, 3, 3), p (B, 3)) -> (B, 9) ``[p, R[:, :, 0], R[:, :, 1]]``."""
    return torch.cat([wrist, rotation[:, :, 0], rotation[:, :, 1]], dim=-1)


def to_hand_frame(query_points: torch.Tensor, rotation: torch.Tensor, wrist: torch.Tensor
                  ) -> torch.Tensor:
    """GF points (B, Q, 3) -> the same points in the hand frame ``R^T (x - p)`` (B, Q, 3)."""
    return torch.einsum("bqi,bij->bqj", query_points - wrist[:, None, :], rotation)


Frame = tuple[torch.Tensor, torch.Tensor]


class _FrameMixin:
    """Shared hand-frame handling of the one- and two-branch decoders."""

    frame_head: HandFrameHead | None

    def hand_frame(self, latent: torch.Tensor) -> Frame | None:
        """Predicted ``(R (B, 3, 3), p (B, 3))`` or None for a decoder without a frame."""
        return None if self.frame_head is None else self.frame_head(latent)

    def predict_hand_joints(self, latent: torch.Tensor) -> torch.Tensor | None:
        """The joint head's (B, 21, 3) hand joints (GF units, in the hand frame of a
        hand-frame decoder; ``out["hand_joints"]`` of ``forward``), or None without a joint
        head (``part_joints``)."""
        branch = self.hand_branch
        return None if branch.joint_head is None else branch.predict_joints(latent)

    @property
    def hand_branch(self) -> SDFDecoder:
        """The :class:`SDFDecoder` that carries the hand SDF and the part and joint heads."""
        raise NotImplementedError

    @staticmethod
    def with_local(query_points: torch.Tensor, frame: Frame | None) -> torch.Tensor:
        """(B, Q, 3) GF points -> (B, Q, 6) ``[x_gf, x_local]``, or unchanged without frame."""
        if frame is None:
            return query_points
        local = to_hand_frame(query_points, frame[0].to(query_points.dtype),
                              frame[1].to(query_points.dtype))
        return torch.cat([query_points, local], dim=-1)


class GraspFieldDecoder(nn.Module, _FrameMixin):
    """One-branch decoder: a single :class:`SDFDecoder` for both SDFs and the parts.

    Parameters
    ----------
    latent_dim : int
    **kwargs
        Forwarded to :class:`SDFDecoder` (width, num_layers, skip_layer, ...).
    """

    def __init__(self, latent_dim: int, hand_frame: int | None = None, **kwargs: Any):
        super().__init__()
        self.frame_head = HandFrameHead(hand_frame) if hand_frame is not None else None
        self.branch = SDFDecoder(latent_dim, num_sdf=2, point_sets=1 if hand_frame is None else 2,
                                 **kwargs)

    def forward(self, query_points: torch.Tensor, latent: torch.Tensor
                ) -> dict[str, torch.Tensor]:
        """``hand_sdf``, ``object_sdf`` (B, Q) GF units and ``part_logits`` (B, Q, 6).

        With ``hand_frame`` the query points also enter in the hand frame stored in the
        latent (:class:`HandFrameHead`).
        """
        frame = self.hand_frame(latent)
        sdf, parts = self.branch(self.with_local(query_points, frame), latent)
        out = {"hand_sdf": sdf[..., 0], "object_sdf": sdf[..., 1]}
        if parts is not None:
            out["part_logits"] = parts
        joints = self.predict_hand_joints(latent)
        if joints is not None:
            out["hand_joints"] = joints
        return out

    @property
    def hand_branch(self) -> SDFDecoder:
        return self.branch


class TwoBranchDecoder(nn.Module, _FrameMixin):
    """Two-branch ("2De") decoder: one :class:`SDFDecoder` per SDF.

    The hand branch also carries the part head. Both read the same latent. Same output
    dictionary as :class:`GraspFieldDecoder`.
    """

    def __init__(self, latent_dim: int, num_parts: int = NUM_PARTS,
                 hand_frame: int | None = None, **kwargs: Any):
        super().__init__()
        self.frame_head = HandFrameHead(hand_frame) if hand_frame is not None else None
        self.hand = SDFDecoder(latent_dim, num_sdf=1, num_parts=num_parts,
                               point_sets=1 if hand_frame is None else 2, **kwargs)
        self.object = SDFDecoder(latent_dim, num_sdf=1, num_parts=0, **kwargs)

    def forward(self, query_points: torch.Tensor, latent: torch.Tensor
                ) -> dict[str, torch.Tensor]:
        """As :meth:`GraspFieldDecoder.forward`; only the hand branch sees the hand frame."""
        frame = self.hand_frame(latent)
        hand_sdf, parts = self.hand(self.with_local(query_points, frame), latent)
        object_sdf, _ = self.object(query_points, latent)
        out = {"hand_sdf": hand_sdf[..., 0], "object_sdf": object_sdf[..., 0]}
        if parts is not None:
            out["part_logits"] = parts
        joints = self.predict_hand_joints(latent)
        if joints is not None:
            out["hand_joints"] = joints
        return out

    @property
    def hand_branch(self) -> SDFDecoder:
        return self.hand


def build_decoder(latent_dim: int, cfg: Mapping[str, Any], hand_frame: int | None = None
                  ) -> nn.Module:
    """Build a decoder from a ``model.decoder`` config section.

    Keys: ``branches`` (1 or 2), ``width``, ``num_layers``, ``skip_layer``, ``skip_width``,
    ``dropout``, ``weight_norm``, ``num_parts``, ``sdf_scale``, ``xyz_scale``,
    ``fourier_bands``, ``part_hidden``, ``part_joints``. ``hand_frame``: offset of a hand frame in the latent
    (:class:`HandFrameHead`); the hand branch then also gets the query point in that frame.
    """
    kwargs: dict[str, Any] = {
        "width": int(cfg.get("width", 512)),
        "num_layers": int(cfg.get("num_layers", 8)),
        "skip_layer": int(cfg.get("skip_layer", 4)),
        "skip_width": cfg.get("skip_width"),
        "dropout": float(cfg.get("dropout", 0.2)),
        "use_weight_norm": bool(cfg.get("weight_norm", True)),
        "num_parts": int(cfg.get("num_parts", NUM_PARTS)),
        "sdf_scale": float(cfg.get("sdf_scale", 0.1)),
        "xyz_scale": float(cfg.get("xyz_scale", 1.0)),
        "fourier_bands": int(cfg.get("fourier_bands", 0)),
        "part_hidden": int(cfg.get("part_hidden", 0)),
        "part_joints": bool(cfg.get("part_joints", False)),
    }
    branches = int(cfg.get("branches", 1))
    if branches == 1:
        return GraspFieldDecoder(latent_dim, hand_frame=hand_frame, **kwargs)
    if branches == 2:
        return TwoBranchDecoder(latent_dim, hand_frame=hand_frame, **kwargs)
    raise ValueError(f"decoder.branches must be 1 or 2, got {branches}")
