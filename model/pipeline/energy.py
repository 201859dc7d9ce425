"""Differentiable energy terms over hand parameters, shared by every optimiser.

The data generator's grasp synthesis, the hand fit to a predicted field and
the physics-aware refinement all minimise sums of these terms over the same
hand parameters (see DESIGN §2). Every term is batched: inputs carry a
leading batch dimension ``B`` and each term returns a ``(B,)`` tensor, so a
batch of independent problems is optimised in one pass.

Units: distances in metres; SDF callables map ``(B, N, 3)`` points (metres)
to ``(B, N)`` signed distances (negative inside).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
import torch

SDFFn = Callable[[torch.Tensor], torch.Tensor]


def joint_limit_penalty(hand_pose: torch.Tensor, joint_axes: torch.Tensor,
                        joint_limits: torch.Tensor) -> torch.Tensor:
    """Squared violation (rad²) of per-joint flexion/abduction/twist limits.

    Parameters
    ----------
    hand_pose : (B, 45) axis-angle, rest-frame axes
    joint_axes : (15, 3, 3) rows flexion, abduction, twist axes
    joint_limits : (15, 3, 2) radians (min, max)
    """
    comps = torch.einsum("jki,bji->bjk", joint_axes, hand_pose.reshape(-1, 15, 3))
    low = torch.relu(joint_limits[..., 0] - comps)
    high = torch.relu(comps - joint_limits[..., 1])
    return (low.square() + high.square()).sum(dim=(1, 2))


def pose_prior(hand_pose: torch.Tensor, hands_mean: torch.Tensor,
               hands_components: torch.Tensor, stds: torch.Tensor | None = None) -> torch.Tensor:
    """Gaussian pose prior in the PCA space of grasping poses (dimensionless).

    ``0.5 * sum((c_k / std_k)^2)`` with ``c = (pose - mean) @ components.T``;
    without ``stds`` the components are weighted by their rank (later
    components, which real grasps use little, cost more).
    """
    coeffs = (hand_pose - hands_mean) @ hands_components.T
    if stds is None:
        stds = 1.0 / (1.0 + torch.arange(coeffs.shape[1], dtype=coeffs.dtype,
                                         device=coeffs.device) / 4.0)
    return 0.5 * (coeffs / stds).square().sum(dim=1)


def penetration_energy(sdf_values: torch.Tensor, weights: torch.Tensor | None = None
                       ) -> torch.Tensor:
    """Sum of squared penetration depths (m²) of points inside a surface.

    Parameters
    ----------
    sdf_values : (B, N) signed distances of hand points to the object
    weights : (N,) per-point weights, optional (e.g. a vertex subset standing for more)
    """
    depth2 = torch.relu(-sdf_values).square()
    return (depth2 if weights is None else depth2 * weights).sum(dim=1)


def soft_min(values: torch.Tensor, temperature: float, dim: int = -1) -> torch.Tensor:
    """Differentiable minimum (``-T log sum exp(-x / T)``), metres in, metres out."""
    return -temperature * torch.logsumexp(-values / temperature, dim=dim)


def contact_attraction(sdf_values: torch.Tensor, zones: list[torch.Tensor],
                       temperature: float = 0.002, reach: float = 0.05) -> torch.Tensor:
    """Pull each contact zone's closest point onto the surface (m²), summed over zones.

    For every zone (a set of hand vertex indices, e.g. a fingertip pad) the
    soft-minimum distance to the object is driven to zero; zones farther than
    ``reach`` are attracted with a bounded (linear) force so one unreachable
    zone does not dominate. :func:`zone_attraction` gives the per-zone terms.

    Parameters
    ----------
    sdf_values : (B, V) signed distance of every hand vertex to the object
    zones : list of (k,) int64 vertex-index tensors
    """
    return zone_attraction(sdf_values, *pad_zones(zones), temperature, reach).sum(dim=1)


def pad_zones(zones: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """Vertex-index sets as one padded (Z, K) long index and its (Z, K) bool mask."""
    width = max(1, max((len(z) for z in zones), default=1))
    index = torch.zeros(len(zones), width, dtype=torch.long)
    mask = torch.zeros(len(zones), width, dtype=torch.bool)
    for i, zone in enumerate(zones):
        index[i, :len(zone)] = torch.as_tensor(zone, dtype=torch.long)
        mask[i, :len(zone)] = True
    return index, mask


def zone_attraction(sdf_values: torch.Tensor, index: torch.Tensor, mask: torch.Tensor,
                    temperature: float = 0.002, reach: float = 0.05) -> torch.Tensor:
    """Per-zone attraction terms (B, Z) m² of :func:`contact_attraction`, all zones at once.

    Parameters
    ----------
    sdf_values : (B, V) signed distance of every hand vertex to the object
    index, mask : (Z, K) padded zones from :func:`pad_zones`
    """
    scaled = -torch.abs(sdf_values[:, index]) / temperature  # (B, Z, K)
    scaled = scaled.masked_fill(~mask, float("-inf"))
    d = -temperature * torch.logsumexp(scaled, dim=2)
    return torch.where(d < reach, d.square(), reach * (2 * d - reach))


def chamfer_one_way(source: torch.Tensor, target: torch.Tensor,
                    source_mask: torch.Tensor | None = None) -> torch.Tensor:
    """Mean squared distance (m²) from each source point to its nearest target point.

    Parameters
    ----------
    source : (B, N, 3)
    target : (B, M, 3)
    source_mask : (B, N) bool, points to include (None = all)
    """
    d2 = torch.cdist(source, target).square().min(dim=2).values
    if source_mask is None:
        return d2.mean(dim=1)
    m = source_mask.to(d2.dtype)
    return (d2 * m).sum(dim=1) / m.sum(dim=1).clamp_min(1.0)


def per_part_chamfer(hand_vertices: torch.Tensor, vertex_parts: torch.Tensor,
                     points: torch.Tensor, point_parts: torch.Tensor,
                     n_parts: int = 6) -> torch.Tensor:
    """Symmetric Chamfer (m²) computed within each hand part, averaged over parts present.

    This is the official GF ``pcl2mano`` objective: predicted hand-surface
    points labelled by the part head are matched only to the same part of the
    hand model, which removes the left/right and finger-swap ambiguities of a
    plain Chamfer fit.

    Parameters
    ----------
    hand_vertices : (B, V, 3) hand model vertices
    vertex_parts : (V,) int64 part of every model vertex
    points : (B, N, 3) target surface points
    point_parts : (B, N) int64 part label of every target point (-1 = ignore)
    """
    total = torch.zeros(hand_vertices.shape[0], dtype=hand_vertices.dtype,
                        device=hand_vertices.device)
    count = torch.zeros_like(total)
    for part in range(n_parts):
        model_pts = hand_vertices[:, vertex_parts == part]
        mask = point_parts == part
        present = mask.any(dim=1)
        if model_pts.shape[1] == 0 or not bool(present.any()):
            continue
        d = torch.cdist(points, model_pts).square()  # (B, N, Vp)
        forward = (d.min(dim=2).values * mask).sum(dim=1) / mask.sum(dim=1).clamp_min(1)
        big = torch.finfo(d.dtype).max / 4
        backward = torch.where(mask[:, :, None], d, big).min(dim=1).values.mean(dim=1)
        term = torch.where(present, forward + backward, torch.zeros_like(forward))
        total = total + term
        count = count + present.to(total.dtype)
    return total / count.clamp_min(1.0)


def shape_prior(betas: torch.Tensor) -> torch.Tensor:
    """``0.5 * |betas|^2`` (betas ~ N(0, I))."""
    return 0.5 * betas.square().sum(dim=1)


@dataclass
class HandParameters:
    """Leaf tensors being optimised (all (B, ·), float32).

    ``hand_pose`` is the full 45-d axis-angle; ``betas`` (B, 10).
    """

    global_orient: torch.Tensor
    hand_pose: torch.Tensor
    betas: torch.Tensor
    transl: torch.Tensor
    frozen: set[str] = field(default_factory=set)

    def tensors(self) -> dict[str, torch.Tensor]:
        return {"global_orient": self.global_orient, "hand_pose": self.hand_pose,
                "betas": self.betas, "transl": self.transl}

    def trainable(self) -> list[torch.Tensor]:
        return [t for k, t in self.tensors().items() if k not in self.frozen]

    def detach(self) -> HandParameters:
        return HandParameters(**{k: t.detach().clone() for k, t in self.tensors().items()})

    def select(self, index: torch.Tensor) -> HandParameters:
        return HandParameters(**{k: t.detach()[index].clone() for k, t in self.tensors().items()})


def optimise(params: HandParameters, energy: Callable[[HandParameters], torch.Tensor],
             steps: int, lr: float | dict[str, float] = 0.01,
             schedule: Callable[[int], float] | None = None) -> torch.Tensor:
    """Minimise a batched energy with Adam, in place; returns the final (B,) energies.

    The energy returns one value per batch element; their sum is minimised,
    which is the same as minimising each independently (no coupling).
    ``lr`` may be one rate or one per parameter name; ``schedule(step)``
    multiplies it. The loop is bounded by ``steps``.
    """
    names = [k for k in params.tensors() if k not in params.frozen]
    for k in names:
        params.tensors()[k].requires_grad_(True)
    rates = lr if isinstance(lr, dict) else dict.fromkeys(names, lr)
    # ``fused``: one kernel per step instead of a dozen small ops (~0.1 ms of a 4 ms step).
    opt = torch.optim.Adam([{"params": [params.tensors()[k]], "lr": rates.get(k, 0.01),
                             "base_lr": rates.get(k, 0.01)} for k in names], fused=True)
    for step in range(int(steps)):
        if schedule is not None:
            for group in opt.param_groups:
                group["lr"] = group["base_lr"] * schedule(step)
        opt.zero_grad(set_to_none=True)
        value = energy(params)
        value.sum().backward()
        opt.step()
    with torch.no_grad():
        final = energy(params).detach()
    for t in params.tensors().values():
        t.requires_grad_(False)
    return final


def keypoint_separation(points: torch.Tensor, pairs: torch.Tensor, min_distance: float) -> torch.Tensor:
    """Penalty (m²) for pairs of keypoints closer than ``min_distance``.

    A cheap self-collision proxy: keypoints of different fingers (joints and
    tips) stand in for the finger volumes around them.

    Parameters
    ----------
    points : (B, K, 3)
    pairs : (P, 2) int64 indices into K
    """
    d = torch.linalg.norm(points[:, pairs[:, 0]] - points[:, pairs[:, 1]], dim=-1)
    return torch.relu(min_distance - d).square().sum(dim=1)


def point_segment_distance(points: torch.Tensor, seg_a: torch.Tensor,
                           seg_b: torch.Tensor) -> torch.Tensor:
    """Distance (m) from points to segments.

    Parameters
    ----------
    points : (B, N, 3)
    seg_a, seg_b : (B, S, 3) segment end points

    Returns
    -------
    (B, N, S)
    """
    ab = seg_b - seg_a  # (B, S, 3)
    ap = points[:, :, None, :] - seg_a[:, None, :, :]  # (B, N, S, 3)
    t = (ap * ab[:, None]).sum(-1) / ab.square().sum(-1).clamp_min(1e-12)[:, None]
    closest = seg_a[:, None] + t.clamp(0, 1)[..., None] * ab[:, None]
    return torch.linalg.norm(points[:, :, None, :] - closest, dim=-1)


@lru_cache(maxsize=8)
def hand_capsules(hand: torch.nn.Module) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Inner capsule proxies of a hand model: one per finger bone plus the palm.

    Returns keypoint index pairs ``(a, b)`` (S,) into the 21 OpenPose keypoints and radii
    (S,) metres: 75 % of the rest skin's nearest approach to each bone (the palmar pad
    side, since joints sit palmar of the tube axis), so the proxies stay inside the skin
    and contact stays possible. For :func:`capsule_penetration`. Cached per hand model
    (the refinement asks for them on every request).
    """
    # OpenPose chains: wrist 0, thumb 1-4, index 5-8, middle 9-12, ring 13-16, little 17-20.
    a_idx, b_idx = [], []
    for f in range(5):
        base = 1 + 4 * f
        for k in range(3):
            a_idx.append(base + k)
            b_idx.append(base + k + 1)
    for f in range(1, 5):  # palm: wrist to each finger's MCP
        a_idx.append(0)
        b_idx.append(1 + 4 * f)
    a_idx.append(0)
    b_idx.append(1)  # thumb metacarpal base
    with torch.no_grad():
        out = hand()
    rest = out.vertices[0].numpy()  # float32, as the dataset build has always used
    joints = out.joints[0].numpy()
    radii = []
    for a, b in zip(a_idx, b_idx, strict=True):
        pa, pb = joints[a], joints[b]
        ab = pb - pa
        t = np.clip((rest - pa) @ ab / (ab @ ab), 0, 1)
        d = np.linalg.norm(rest - (pa + t[:, None] * ab), axis=1)
        mid = (t > 0.3) & (t < 0.7)
        radii.append(0.75 * float(np.quantile(d[mid], 0.05)) if mid.any() else 0.004)
    return (torch.as_tensor(a_idx), torch.as_tensor(b_idx),
            torch.as_tensor(radii, dtype=torch.float32))


def capsule_penetration(points: torch.Tensor, seg_a: torch.Tensor, seg_b: torch.Tensor,
                        radii: torch.Tensor) -> torch.Tensor:
    """Squared depth (m²) of points inside a set of capsules, summed.

    The symmetric counterpart of :func:`penetration_energy`: object surface
    points inside the hand's capsule proxies (one per bone), so thin object
    parts cannot pass *through* a finger between its vertices.

    Parameters
    ----------
    points : (B, N, 3) object surface points
    seg_a, seg_b : (B, S, 3) capsule axes (posed bones)
    radii : (S,) capsule radii, metres
    """
    depth = torch.relu(radii - point_segment_distance(points, seg_a, seg_b))
    return depth.square().sum(dim=(1, 2))


FINGER_JOINTS: dict[int, tuple[int, int, int]] = {
    1: (13, 14, 15), 2: (1, 2, 3), 3: (4, 5, 6), 4: (10, 11, 12), 5: (7, 8, 9)}
"""Hand part (1 thumb ... 5 pinky) -> its three joints (1-based, MANO's 15-joint order)."""


def squeeze_fingers(hand: torch.nn.Module, params: HandParameters, sdf: SDFFn,
                    step_rad: float, rounds: int, reach_m: float, depth_m: float) -> int:
    """GraspIt-style squeeze: flex each finger near the object until it presses (in place).

    Touching contacts carry no friction in simulation. In each round, every finger whose
    closest vertex is within ``reach_m`` of the surface but not yet ``depth_m`` inside
    has its three joints flexed by ``step_rad`` about their flexion axes; at most
    ``rounds`` rounds, stopping early once no finger moves.

    Parameters
    ----------
    hand : HandModel (``joint_axes`` and ``vertex_parts`` needed)
    params : HandParameters (B, ·); ``hand_pose`` is updated in place
    sdf : ``(B, V, 3) metres -> (B, V)`` object signed distance, metres

    Returns
    -------
    rounds : the number of rounds that moved a finger
    """
    flex = torch.as_tensor(hand.joint_axes[:, 0], dtype=torch.float32)  # (15, 3)
    parts = torch.as_tensor(hand.vertex_parts)
    done = 0
    with torch.no_grad():
        for _ in range(rounds):
            out = hand(params.global_orient, params.hand_pose, params.betas, params.transl)
            sdf_v = sdf(out.vertices)
            moved = False
            pose = params.hand_pose.reshape(-1, 15, 3)
            for part, joints in FINGER_JOINTS.items():
                closest = sdf_v[:, parts == part].amin(dim=1)
                press = (closest < reach_m) & (closest > -depth_m)
                if bool(press.any()):
                    moved = True
                    for j in joints:
                        pose[:, j - 1] += step_rad * press[:, None] * flex[j - 1]
            params.hand_pose = pose.reshape(-1, 45)
            if not moved:
                break
            done += 1
    return done
