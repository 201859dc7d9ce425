"""Training losses of the grasping field and the baseline.

All SDFs are in GF units (metres × ``GF_SCALE``); the clamp δ is 1 cm metric, i.e.
``0.01 * GF_SCALE`` = 0.03 GF units. Shapes: ``B`` grasps, ``Q`` query points each.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F

from model.config import GF_SCALE
from model.nets.decoder import to_hand_frame

DEFAULT_CLAMP_GF = 0.01 * GF_SCALE


def clamped_l1(pred: torch.Tensor, target: torch.Tensor, delta: float = DEFAULT_CLAMP_GF,
               weight: torch.Tensor | None = None, pass_through: bool = False) -> torch.Tensor:
    """Mean of ``|clamp(pred) - clamp(target)|``, clamp to ``[-delta, delta]``.

    Parameters
    ----------
    pred, target : (B, Q) float, GF units
    delta : float
        Clamp, GF units.
    weight : (B, Q) float, optional
        0/1 mask of supervised points; the mean runs over supervised points only.
    pass_through : bool
        Do not clamp the prediction where the target lies inside the band. The paper's
        form has zero gradient wherever the prediction left the band, so a network that
        overshoots to ``> delta`` everywhere (measured: early in a run with free-space
        points) never comes back; with ``pass_through`` such points keep a gradient.
        Identical value whenever the prediction is inside the band.

    Returns
    -------
    () float, GF units
    """
    if pass_through:
        inside = target.abs() < delta
        pred_c = torch.where(inside, pred, pred.clamp(-delta, delta))
    else:
        pred_c = pred.clamp(-delta, delta)
    err = (pred_c - target.clamp(-delta, delta)).abs()
    if weight is None:
        return err.mean()
    return (err * weight).sum() / weight.sum().clamp_min(1.0)


def other_mesh_masks(hand_sdf: torch.Tensor, object_sdf: torch.Tensor
                     ) -> tuple[torch.Tensor, torch.Tensor]:
    """The paper's mask: which points supervise which SDF while it is on.

    A point was sampled near the surface it is nearer to (``|hand_sdf|`` vs
    ``|object_sdf|`` of the ground truth). Hand-near points are not supervised on the
    object SDF and vice versa.

    Parameters
    ----------
    hand_sdf, object_sdf : (B, Q) float, ground truth (any units, same for both)

    Returns
    -------
    hand_weight, object_weight : (B, Q) float, 0/1
    """
    hand_near = hand_sdf.abs() < object_sdf.abs()
    return hand_near.float(), (~hand_near).float()


def reconstruction_loss(pred_hand: torch.Tensor, pred_object: torch.Tensor,
                        hand_sdf: torch.Tensor, object_sdf: torch.Tensor,
                        delta: float = DEFAULT_CLAMP_GF, mask: bool = True,
                        pass_through: bool = False) -> dict[str, torch.Tensor]:
    """L_rec for both SDFs with the optional other-mesh mask.

    Parameters
    ----------
    pred_hand, pred_object, hand_sdf, object_sdf : (B, Q) float, GF units
    delta : float
        Clamp, GF units.
    mask : bool
        Apply :func:`other_mesh_masks`.
    pass_through : bool
        See :func:`clamped_l1`.

    Returns
    -------
    dict
        ``hand`` and ``object`` clamped L1 (GF units, scalars).
    """
    if mask:
        w_hand, w_object = other_mesh_masks(hand_sdf, object_sdf)
    else:
        w_hand = w_object = None
    return {
        "hand": clamped_l1(pred_hand, hand_sdf, delta, w_hand, pass_through),
        "object": clamped_l1(pred_object, object_sdf, delta, w_object, pass_through),
    }


def kl_divergence(mu: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """KL(N(mu, exp(log_std)²) || N(0, I)), summed over latent dims, mean over the batch.

    Parameters
    ----------
    mu, log_std : (B, D) float

    Returns
    -------
    () float, nats
    """
    kl = 0.5 * (mu.pow(2) + torch.exp(2 * log_std) - 1.0) - log_std
    return kl.sum(dim=1).mean()


def joint_distance(pred_joints: torch.Tensor, joints: torch.Tensor, rotation: torch.Tensor,
                   wrist: torch.Tensor) -> torch.Tensor:
    """Mean keypoint distance of the skeleton-aware part head's joint regression.

    Parameters
    ----------
    pred_joints : (B, 21, 3) GF units, in the hand (wrist) frame (``out["hand_joints"]``)
    joints : (B, 21, 3) GF units, the true keypoints in the GF frame
    rotation, wrist : (B, 3, 3), (B, 3) the hand frame (GF units) the prediction is in

    Returns
    -------
    () float, GF units (divide by ``GF_SCALE`` for metres)
    """
    return (pred_joints - to_hand_frame(joints, rotation, wrist)).norm(dim=-1).mean()


def part_cross_entropy(part_logits: torch.Tensor, hand_part: torch.Tensor) -> torch.Tensor:
    """Cross-entropy of the part head, ignoring label −1 (far from the hand).

    Parameters
    ----------
    part_logits : (B, Q, 6) float
    hand_part : (B, Q) int64, −1 = ignore

    Returns
    -------
    () float; 0 (with a gradient path) when no point is labelled
    """
    logits = part_logits.reshape(-1, part_logits.shape[-1]).float()
    labels = hand_part.reshape(-1)
    valid = labels >= 0
    loss = F.cross_entropy(logits, labels.clamp_min(0), reduction="none")
    return (loss * valid).sum() / valid.sum().clamp_min(1)


def interpenetration_loss(pred_hand: torch.Tensor, pred_object: torch.Tensor) -> torch.Tensor:
    """L_ip: mean over points of ``max(-(sdf_h + sdf_o), 0)`` (GF units).

    Positive where a point is deep inside both surfaces (the paper's Σ, averaged so that
    its scale does not depend on the number of query points).
    """
    return F.relu(-(pred_hand + pred_object)).mean()


def contact_loss(pred_hand: torch.Tensor, pred_object: torch.Tensor,
                 alpha: float = 0.005, delta: float = DEFAULT_CLAMP_GF) -> torch.Tensor:
    """L_cont: pull the object surface onto predicted hand-surface points.

    For points the network puts on the hand surface (``|sdf_h| < delta``) the loss is
    ``min(alpha * (sdf_o / delta)², 1)``, averaged over those points: with ``sdf_o`` in
    units of the clamp, ``alpha`` plays the paper's α.

    Parameters
    ----------
    pred_hand, pred_object : (B, Q) float, GF units
    alpha : float
    delta : float
        GF units.
    """
    near = (pred_hand.detach().abs() < delta).float()
    term = torch.clamp(alpha * (pred_object / delta).pow(2), max=1.0)
    return (term * near).sum() / near.sum().clamp_min(1.0)


def frame_loss(rotation: torch.Tensor, wrist: torch.Tensor, target_rotation: torch.Tensor,
               target_wrist: torch.Tensor, reach: float = 0.1 * GF_SCALE) -> torch.Tensor:
    """Hand-frame error as a distance: mean over the wrist and three points ``reach`` along
    the frame's axes of their distance under the predicted vs the true frame (GF units).

    Parameters
    ----------
    rotation, target_rotation : (B, 3, 3) float
    wrist, target_wrist : (B, 3) float, GF units
    reach : float
        GF units (default 10 cm, about the palm-to-fingertip scale).
    """
    anchors = torch.cat([torch.zeros(1, 3), torch.eye(3) * reach]).to(rotation)  # (4, 3)
    pred = anchors @ rotation.transpose(1, 2) + wrist[:, None, :]
    true = anchors @ target_rotation.transpose(1, 2) + target_wrist[:, None, :]
    return (pred - true).norm(dim=-1).mean()


def free_space_points(hand_points: torch.Tensor, rotation: torch.Tensor, wrist: torch.Tensor,
                      box_local: tuple[tuple[float, float, float], tuple[float, float, float]],
                      num: int, min_distance: float, generator: torch.Generator | None = None
                      ) -> tuple[torch.Tensor, torch.Tensor]:
    """Points certainly outside the hand, with no stored SDF needed.

    Uniform in the hand's box (``box_local``, hand frame, GF units) placed by the true
    frame; a point farther than ``min_distance`` from every hand surface sample is outside
    the hand (no hand part is thicker than twice that), so its clamped hand SDF is ``+δ``
    as long as ``min_distance`` minus the sample spacing exceeds δ.

    Parameters
    ----------
    hand_points : (B, N, 3) GF frame, hand surface samples
    rotation, wrist : (B, 3, 3), (B, 3) GF units, the true hand frame
    box_local : GF units
    num : points drawn per grasp
    min_distance : GF units

    Returns
    -------
    points (B, num, 3) GF frame, weight (B, num) float 0/1 (1 = certainly free)
    """
    b = hand_points.shape[0]
    lo = torch.tensor(box_local[0], dtype=hand_points.dtype, device=hand_points.device)
    hi = torch.tensor(box_local[1], dtype=hand_points.dtype, device=hand_points.device)
    u = torch.rand(b, num, 3, generator=generator).to(hand_points)
    local = lo + u * (hi - lo)
    points = local @ rotation.transpose(1, 2) + wrist[:, None, :]
    dist = torch.cdist(points, hand_points).min(dim=2).values
    return points, (dist > min_distance).float()


def free_space_loss(pred_hand: torch.Tensor, weight: torch.Tensor,
                    delta: float = DEFAULT_CLAMP_GF) -> torch.Tensor:
    """Clamped L1 against ``+δ`` at certainly-free points: mean of ``δ - clamp(pred)``."""
    err = delta - pred_hand.clamp(-delta, delta)
    return (err * weight).sum() / weight.sum().clamp_min(1.0)


def hand_parameter_loss(pred: dict[str, torch.Tensor], target: dict[str, torch.Tensor]
                        ) -> torch.Tensor:
    """Baseline: mean squared error on ``hand_pose`` (rad) and ``betas``."""
    return F.mse_loss(pred["hand_pose"], target["hand_pose"]) + F.mse_loss(
        pred["betas"], target["betas"])


def vertex_loss(pred_vertices: torch.Tensor, target_vertices: torch.Tensor) -> torch.Tensor:
    """Baseline: mean Euclidean distance between corresponding vertices (GF units)."""
    return (pred_vertices - target_vertices).norm(dim=-1).mean()
