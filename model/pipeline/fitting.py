"""Fit the hand model to predicted hand-surface points labelled by part (official ``pcl2mano``).

Objective: the per-part Chamfer distance between the target points and the hand model's
vertices of the same part (palm to palm, thumb to thumb, ...), which removes the
finger-swap and mirror ambiguities of a plain Chamfer fit. Procedure, batched over
grasps × initialisations in one optimisation:

1. initial rigid pose per grasp from the part centroids: the Kabsch rotation and
   translation mapping the rest hand's part centroids (in the mean grasping pose) onto
   the target's; the other initialisations perturb it by random rotations;
2. rigid stage: Adam on ``global_orient`` and ``transl``;
3. full stage: all parameters, with the pose prior, joint limits and shape prior;
4. keep, per grasp, the initialisation with the lowest per-part Chamfer.

All positions are metres in the frame of the target points.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray

from model.geometry.transforms import axis_angle_to_matrix, matrix_to_axis_angle
from model.hand import HandModel
from model.pipeline.energy import (
    HandParameters,
    joint_limit_penalty,
    optimise,
    pose_prior,
    shape_prior,
)

NUM_PARTS = 6
CM2_PER_M2 = 1.0e4


@dataclass
class FitConfig:
    """Settings of :func:`fit_hand`.

    Attributes
    ----------
    num_inits : initialisations per grasp (the first is the centroid Kabsch pose)
    rigid_steps, full_steps : Adam steps of the two stages
    num_points : target points used (random subset, seeded)
    perturb_deg : largest random rotation of the other initialisations, degrees
    match_every : recompute the nearest-neighbour matches every this many steps
    lr_scale : multiplies every Adam learning rate of both stages
    pose_weight, joint_limit_weight, shape_weight : prior weights; the Chamfer term is
        in cm², the pose prior dimensionless, the joint-limit penalty in rad²
    keypoint_weight : weight of the keypoint term when :func:`fit_hand` is given target
        keypoints: mean squared distance of the 21 joints to them, cm² (like the Chamfer)
    """

    num_inits: int = 4
    rigid_steps: int = 30
    full_steps: int = 120
    num_points: int = 800
    perturb_deg: float = 40.0
    match_every: int = 3
    pose_weight: float = 2.0e-4
    joint_limit_weight: float = 1.0
    shape_weight: float = 1.0e-3
    lr_scale: float = 1.0
    keypoint_weight: float = 1.0


@dataclass
class FitOutput:
    """Best fit per grasp (torch, float32, metres).

    Attributes
    ----------
    params : HandParameters, (G, ·)
    vertices : (G, V, 3)
    joints : (G, 21, 3) OpenPose order
    chamfer_m2 : (G,) per-part symmetric Chamfer of the kept fit, m²
    fit_error_m : (G,) mean distance of the target points to the same part of the hand, m
    """

    params: HandParameters
    vertices: torch.Tensor
    joints: torch.Tensor
    chamfer_m2: torch.Tensor
    fit_error_m: torch.Tensor


class PartTargets:
    """Target points grouped by part, padded per part: (B, N_p, 3) points and (B, N_p) masks."""

    def __init__(self, points: list[NDArray[np.floating]], parts: list[NDArray[np.integer]],
                 vertex_parts: NDArray[np.integer], max_part_vertices: int = 300) -> None:
        # An evenly strided subset of each part's vertices keeps the nearest-neighbour
        # matrices small (the palm alone has ~860 vertices); ~4 mm spacing is ample.
        self.vertex_index = []
        for p in range(NUM_PARTS):
            index = np.flatnonzero(vertex_parts == p)
            stride = max(1, math.ceil(len(index) / max_part_vertices))
            self.vertex_index.append(torch.as_tensor(index[::stride]))
        self.points: list[torch.Tensor] = []
        self.masks: list[torch.Tensor] = []
        for p in range(NUM_PARTS):
            groups = [np.asarray(x, np.float32)[np.asarray(lab) == p]
                      for x, lab in zip(points, parts, strict=True)]
            width = max(1, max(len(g) for g in groups))
            pts = torch.zeros(len(groups), width, 3)
            mask = torch.zeros(len(groups), width, dtype=torch.bool)
            for i, g in enumerate(groups):
                pts[i, : len(g)] = torch.from_numpy(g)
                mask[i, : len(g)] = True
            self.points.append(pts)
            self.masks.append(mask)

    def repeat(self, times: int) -> PartTargets:
        """Each grasp's targets repeated ``times`` times (grasp-major), for the initialisations."""
        out = PartTargets.__new__(PartTargets)
        out.vertex_index = self.vertex_index
        out.points = [p.repeat_interleave(times, dim=0) for p in self.points]
        out.masks = [m.repeat_interleave(times, dim=0) for m in self.masks]
        return out

    def on_rows(self, rows: NDArray[np.integer]) -> PartTargets:
        """The same targets, with model vertices addressed as rows of ``rows`` (sorted
        vertex ids of a :class:`~model.hand.model.HandSubset` holding every part vertex)."""
        rows = np.asarray(rows)
        out = PartTargets.__new__(PartTargets)
        out.vertex_index = [torch.as_tensor(np.searchsorted(rows, index.numpy()))
                            for index in self.vertex_index]
        if not all(np.array_equal(rows[i.numpy()], j.numpy())
                   for i, j in zip(out.vertex_index, self.vertex_index, strict=True)):
            raise ValueError("rows must contain every part vertex of the targets")
        out.points, out.masks = self.points, self.masks
        return out

    def centroids(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-grasp part centroids (G, 6, 3) and presence (G, 6) bool."""
        cents, present = [], []
        for pts, mask in zip(self.points, self.masks, strict=True):
            m = mask.float()
            cents.append((pts * m[..., None]).sum(1) / m.sum(1, keepdim=True).clamp_min(1.0))
            present.append(mask.any(1))
        return torch.stack(cents, 1), torch.stack(present, 1)

    def packed(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """All parts in one padded layout, for :meth:`chamfer` (built once).

        Returns
        -------
        vertex_index : (6, V) long, each part's model vertices, padded with repeats of
            the part's first vertex
        vertex_mask : (6, V) bool, real entries of ``vertex_index``
        points : (B, 6, N, 3) target points per part, padded with repeats of the part's
            first target point (zeros for a part without targets)
        mask : (B, 6, N) bool, real target points

        Padding with repeats means a nearest-neighbour search needs no mask: a repeat
        is as near as the entry it repeats.
        """
        if not hasattr(self, "_packed"):
            width_v = max(1, max(len(i) for i in self.vertex_index))
            vidx = torch.zeros(NUM_PARTS, width_v, dtype=torch.long)
            vmask = torch.zeros(NUM_PARTS, width_v, dtype=torch.bool)
            for p, index in enumerate(self.vertex_index):
                vidx[p, :len(index)] = index
                vidx[p, len(index):] = index[0] if len(index) else 0
                vmask[p, :len(index)] = True
            width_n = max(p.shape[1] for p in self.points)
            batch = self.points[0].shape[0]
            pts = torch.zeros(batch, NUM_PARTS, width_n, 3)
            mask = torch.zeros(batch, NUM_PARTS, width_n, dtype=torch.bool)
            for p, (part_pts, part_mask) in enumerate(zip(self.points, self.masks, strict=True)):
                pts[:, p, :part_pts.shape[1]] = part_pts
                mask[:, p, :part_mask.shape[1]] = part_mask
            first = torch.gather(pts, 2, mask.to(torch.uint8).argmax(2)[..., None, None]
                                 .expand(-1, -1, 1, 3))
            pts = torch.where(mask[..., None], pts, first)
            # A part counts for a grasp when it has targets and the model has vertices there.
            mask &= vmask.any(1)[None, :, None]
            self._packed = (vidx, vmask, pts, mask)
        return self._packed

    def _match(self, pts: torch.Tensor, model_pts: torch.Tensor
               ) -> tuple[torch.Tensor, torch.Tensor]:
        """Nearest model vertex of each target (B, 6, N) and nearest target of each model
        vertex (B, 6, V), as indices into the padded layout of :meth:`packed`.

        One distance matrix per part over that part's own block only: the palm holds most
        targets, so one padded (B, 6, N, V) matrix was mostly padding (a reconstruction's
        fit: 4-5x the distances, a third of its time). A padding entry repeats its part's
        first entry and gets that entry's match, as it did in the padded matrix.
        """
        batch = pts.shape[0]
        to_model = torch.zeros(batch, NUM_PARTS, pts.shape[2], dtype=torch.long)
        to_target = torch.zeros(batch, NUM_PARTS, model_pts.shape[2], dtype=torch.long)
        for p, (part_pts, index) in enumerate(zip(self.points, self.vertex_index,
                                                  strict=True)):
            n_p, v_p = part_pts.shape[1], max(1, len(index))  # the part's own block
            dist = torch.cdist(pts[:, p, :n_p], model_pts[:, p, :v_p])  # (B, n_p, v_p)
            # ``min(...).indices`` is ~3x faster than ``argmin`` here on CPU.
            near_model = dist.min(dim=2).indices
            near_target = dist.min(dim=1).indices
            to_model[:, p, :n_p] = near_model
            to_model[:, p, n_p:] = near_model[:, :1]
            to_target[:, p, :v_p] = near_target
            to_target[:, p, v_p:] = near_target[:, :1]
        return to_model, to_target

    def chamfer(self, vertices: torch.Tensor, refresh: bool = True
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-part symmetric Chamfer (B,) m² and mean one-way target→hand distance (B,) m.

        The Chamfer averages, over the parts that have targets, the mean squared distance
        of each target point to the nearest model vertex of its part plus that of each
        model vertex of the part to the nearest target of the part. All parts are handled
        at once in a padded layout (:meth:`packed`): the step cost of a batch-1 fit is
        mostly per-op overhead, which a loop over six parts multiplied.

        ``refresh=False`` reuses the nearest-neighbour matches of the last refreshed call
        (ICP-style; the matches change little between small optimiser steps, and finding
        them is most of the cost).
        """
        vidx, vmask, pts, mask = self.packed()
        batch = vertices.shape[0]
        model_pts = vertices[:, vidx.reshape(-1)].reshape(batch, NUM_PARTS, -1, 3)
        if refresh or not hasattr(self, "_matches"):
            # Nearest neighbours without autograd (the distance matrices are the cost),
            # then differentiable distances of the matched pairs only: the gradient of a
            # min is the gradient of its argmin term, so this is exact and ~20x faster.
            with torch.no_grad():
                self._matches = self._match(pts, model_pts.detach())
        to_model, to_target = self._matches
        m = mask.to(vertices.dtype)
        vm = vmask.to(vertices.dtype)[None]
        matched = torch.gather(model_pts, 2, to_model[..., None].expand(-1, -1, -1, 3))
        near = (pts - matched).square().sum(-1)  # (B, 6, N)
        n_part = m.sum(2)
        forward = (near * m).sum(2) / n_part.clamp_min(1.0)
        matched_t = torch.gather(pts, 2, to_target[..., None].expand(-1, -1, -1, 3))
        backward = ((model_pts - matched_t).square().sum(-1) * vm).sum(2) / vm.sum(2).clamp_min(1.0)
        present = (n_part > 0).to(vertices.dtype)  # (B, 6)
        total = (present * (forward + backward)).sum(1)
        one_way = ((near.detach() + 1e-12).sqrt() * m).sum((1, 2))
        return (total / present.sum(1).clamp_min(1.0),
                one_way / n_part.sum(1).clamp_min(1.0))


def kabsch(source: torch.Tensor, target: torch.Tensor, weights: torch.Tensor
           ) -> tuple[torch.Tensor, torch.Tensor]:
    """Weighted least-squares rotation and translation with ``target ≈ R source + t``.

    Parameters
    ----------
    source, target : (G, K, 3)
    weights : (G, K) non-negative

    Returns
    -------
    R : (G, 3, 3), t : (G, 3)
    """
    w = weights[..., None] / weights.sum(1)[:, None, None].clamp_min(1e-9)
    mu_s, mu_t = (w * source).sum(1), (w * target).sum(1)
    cov = ((target - mu_t[:, None]) * w).transpose(1, 2) @ (source - mu_s[:, None])
    u, _, vt = torch.linalg.svd(cov)
    d = torch.sign(torch.linalg.det(u @ vt))
    fix = torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], -1))
    rot = u @ fix @ vt
    return rot, mu_t - (rot @ mu_s[..., None])[..., 0]


def _random_rotations(n: int, max_angle: float, gen: torch.Generator) -> torch.Tensor:
    axis = torch.randn(n, 3, generator=gen)
    axis = axis / axis.norm(dim=1, keepdim=True).clamp_min(1e-9)
    angle = max_angle * torch.rand(n, 1, generator=gen)
    return axis_angle_to_matrix(axis * angle)


def initial_parameters(hand: HandModel, targets: PartTargets, num_inits: int, perturb_rad: float,
                       seed: int | Sequence[int],
                       frames: list[tuple[ArrayLike, ArrayLike]] | None = None,
                       init_pose: ArrayLike | None = None
                       ) -> HandParameters:
    """Batched initialisations (G * num_inits, grasp-major) from the part centroids, or
    from known wrist frames (``frames``: per grasp rotation (3, 3) and wrist (3,) metres,
    e.g. a hand-frame field's latent); the other initialisations perturb the first.
    ``seed``: one seed for all perturbations, or one per grasp (grasp ``g``'s then do not
    depend on the other grasps). ``init_pose``: (G, 45) axis-angle finger poses to start
    from instead of the mean pose (e.g. the grasp-bank hand a latent came from); the wrist
    frame is placed the same way (the root joint does not move with the pose)."""
    g = targets.points[0].shape[0]
    pose = hand.hands_mean.detach().reshape(1, 45).float()
    with torch.no_grad():
        rest = hand(hand_pose=pose)
    rest_v = rest.vertices[0]
    root = rest.joints16[0, 0]
    rest_cent = torch.stack([rest_v[idx].mean(0) if len(idx) else torch.zeros(3)
                             for idx in targets.vertex_index])
    tgt_cent, present = targets.centroids()
    if frames is not None:
        if len(frames) != g:
            raise ValueError(f"{len(frames)} frames for {g} grasps")
        rot = torch.stack([torch.as_tensor(np.asarray(r), dtype=torch.float32) for r, _ in frames])
        wrist = torch.stack([torch.as_tensor(np.asarray(w), dtype=torch.float32) for _, w in frames])
        # x = R (x_rest - j0) + wrist, written as R x_rest + t
        t = wrist - (rot @ root[:, None])[..., 0]
    else:
        weights = present.float() * torch.tensor([3.0, 1, 1, 1, 1, 1])  # the palm anchors
        rot, t = kabsch(rest_cent.expand(g, -1, -1), tgt_cent, weights)
        # Fewer than three parts: no reliable rotation, keep the identity, match centroids.
        few = present.sum(1) < 3
        if bool(few.any()):
            rot[few] = torch.eye(3)
            n = present.sum(1, keepdim=True).clamp_min(1)
            mean_t = (tgt_cent * present[..., None]).sum(1) / n
            mean_r = (rest_cent[None] * present[..., None]).sum(1) / n
            t[few] = (mean_t - mean_r)[few]
    rot = rot.repeat_interleave(num_inits, 0)
    t = t.repeat_interleave(num_inits, 0)
    centre = tgt_cent[:, 0].repeat_interleave(num_inits, 0)  # rotate about the palm centroid
    if isinstance(seed, int | np.integer):
        perturb = _random_rotations(len(rot), perturb_rad, torch.Generator().manual_seed(int(seed)))
    else:
        if len(seed) != g:
            raise ValueError(f"{len(seed)} seeds for {g} grasps")
        perturb = torch.cat([_random_rotations(num_inits, perturb_rad,
                                               torch.Generator().manual_seed(int(s)))
                             for s in seed])
    perturb[::num_inits] = torch.eye(3)
    new_rot = perturb @ rot
    # x -> P (R x + t - c) + c
    new_t = (perturb @ (t - centre)[..., None])[..., 0] + centre
    # The hand rotates about its root joint: x = R (x_rest - j0) + j0 + transl.
    transl = new_t + (new_rot @ root[:, None])[..., 0] - root
    b = len(rot)
    hand_pose = pose.repeat(b, 1)
    if init_pose is not None:
        start = torch.as_tensor(np.asarray(init_pose, np.float32))
        if start.shape != (g, 45) or not bool(torch.isfinite(start).all()):
            raise ValueError(f"init_pose must be finite ({g}, 45), got {tuple(start.shape)}")
        hand_pose = start.repeat_interleave(num_inits, 0)
    return HandParameters(global_orient=matrix_to_axis_angle(new_rot).float().contiguous(),
                          hand_pose=hand_pose.contiguous(),
                          betas=torch.zeros(b, hand.shapedirs.shape[-1]),
                          transl=transl.float().contiguous())


PALM_KEYPOINTS = (0, 1, 5, 9, 13, 17)
"""OpenPose rows of the wrist and the five finger bases: they move with the palm, so the
initial wrist frame from keypoints weights them most."""


def keypoint_frames(hand: HandModel, keypoints: torch.Tensor) -> list[tuple[NDArray, NDArray]]:
    """Wrist frames (rotation (3, 3), wrist (3,) metres) that best put the rest hand's 21
    joints on ``keypoints`` (G, 21, 3) metres, OpenPose order: a weighted Kabsch (palm rows
    3×), the start of :func:`fit_hand` when it is given keypoints."""
    pose = hand.hands_mean.detach().reshape(1, 45).float()
    with torch.no_grad():
        rest = hand(hand_pose=pose)
    g = keypoints.shape[0]
    weights = torch.ones(g, keypoints.shape[1])
    weights[:, list(PALM_KEYPOINTS)] = 3.0
    rot, t = kabsch(rest.joints[0].expand(g, -1, -1), keypoints.float(), weights)
    wrist = (rot @ rest.joints16[0, 0][:, None])[..., 0] + t
    return [(rot[i].numpy(), wrist[i].numpy()) for i in range(g)]


def _cosine(steps: int) -> Callable[[int], float]:
    return lambda step: 0.1 + 0.9 * 0.5 * (1.0 + math.cos(math.pi * step / max(steps, 1)))


def fit_hand(hand: HandModel, points: list[ArrayLike], parts: list[ArrayLike],
             config: FitConfig | None = None, seed: int | Sequence[int] = 0,
             frames: list[tuple[ArrayLike, ArrayLike]] | None = None,
             keypoints: ArrayLike | None = None, init_pose: ArrayLike | None = None
             ) -> FitOutput:
    """Fit the hand model to part-labelled surface points, several grasps at once; the
    kept initialisation of each grasp is the one of lowest final Chamfer (plus keypoint term).

    Parameters
    ----------
    hand : HandModel
    points : list of G arrays (N_g, 3), metres
        Predicted (or sampled) hand-surface points of each grasp.
    parts : list of G arrays (N_g,) int
        Part label of each point (0 palm .. 5 little; other values ignored).
    config : FitConfig, optional
    seed : int or sequence of G ints
        Seeds the point subsets and the initialisations (same seed, same fit). One seed
        per grasp makes each grasp's subset and initialisations its own: fitting grasp
        ``g`` alone with ``seed[g]`` starts from the same state.
    frames : list of G (rotation (3, 3), wrist (3,) metres), optional
        Known wrist frames to start from instead of the part-centroid Kabsch pose.
    keypoints : (G, 21, 3) float, metres, OpenPose order, optional
        Target joints (e.g. an image network's joint head): both stages add
        ``config.keypoint_weight`` × their mean squared distance (cm²) to the hand's joints,
        and, without ``frames``, the fit starts from the wrist frame that best fits them
        (:func:`keypoint_frames`).
    init_pose : (G, 45) float, axis-angle radians, optional
        Finger poses to start from instead of the mean pose (:func:`initial_parameters`).

    Returns
    -------
    FitOutput
        The kept fit of each grasp.
    """
    cfg = config or FitConfig()
    per_grasp = not isinstance(seed, int | np.integer)
    if per_grasp and len(seed) != len(points):  # type: ignore[arg-type]
        raise ValueError(f"{len(seed)} seeds for {len(points)} grasps")  # type: ignore[arg-type]
    shared = None if per_grasp else np.random.default_rng(int(seed))  # type: ignore[arg-type]
    sub_points, sub_parts = [], []
    for g, (x, lab) in enumerate(zip(points, parts, strict=True)):
        x, lab = np.asarray(x, np.float32), np.asarray(lab, np.int64)
        if len(x) > cfg.num_points:
            rng = shared or np.random.default_rng(int(seed[g]))  # type: ignore[index]
            keep = rng.choice(len(x), cfg.num_points, replace=False)
            x, lab = x[keep], lab[keep]
        sub_points.append(x)
        sub_parts.append(lab)
    targets = PartTargets(sub_points, sub_parts, np.asarray(hand.vertex_parts))
    inits = max(1, int(cfg.num_inits))
    batch_targets = targets.repeat(inits)
    key_t: torch.Tensor | None = None
    if keypoints is not None:
        key_t = torch.as_tensor(np.asarray(keypoints, np.float32))
        if key_t.shape != (len(points), 21, 3) or not bool(torch.isfinite(key_t).all()):
            raise ValueError(f"keypoints must be finite ({len(points)}, 21, 3), "
                             f"got {tuple(key_t.shape)}")
        if frames is None:
            frames = keypoint_frames(hand, key_t)  # type: ignore[assignment]
        key_t = key_t.repeat_interleave(inits, 0)
    params = initial_parameters(hand, targets, inits, math.radians(cfg.perturb_deg), seed, frames,
                                init_pose)
    axes = torch.as_tensor(hand.joint_axes, dtype=torch.float32) if hand.joint_axes is not None else None
    limits = (torch.as_tensor(hand.joint_limits, dtype=torch.float32)
              if hand.joint_limits is not None else None)
    mean = hand.hands_mean.detach().float()
    comps = hand.hands_components.detach().float()

    # The loop skins only the vertices the Chamfer reads (~70 % of the mesh): the same
    # positions (exact subset of the skinning), a smaller forward and backward per step
    # (measured in-process: 0.60 against 0.63 s for one grasp, 1.07 against 1.11 s for 4).
    skin = hand.subset(torch.cat(targets.vertex_index).numpy())
    skin_targets = batch_targets.on_rows(skin.vertex_ids)
    calls = [0]

    def data_cm2(p: HandParameters) -> torch.Tensor:
        """Per-part Chamfer (cm²), plus the keypoint term when keypoints are given."""
        out = skin(p.global_orient, p.hand_pose, p.betas, p.transl)
        refresh = calls[0] % cfg.match_every == 0
        calls[0] += 1
        e = skin_targets.chamfer(out.vertices, refresh)[0] * CM2_PER_M2
        if key_t is not None:
            e = e + cfg.keypoint_weight * CM2_PER_M2 * (out.joints - key_t).square().sum(-1).mean(1)
        return e

    def full_energy(p: HandParameters) -> torch.Tensor:
        e = data_cm2(p) + cfg.pose_weight * pose_prior(p.hand_pose, mean, comps)
        e = e + cfg.shape_weight * shape_prior(p.betas)
        if axes is not None and limits is not None:
            e = e + cfg.joint_limit_weight * joint_limit_penalty(p.hand_pose, axes, limits)
        return e

    params.frozen = {"hand_pose", "betas"}
    k = cfg.lr_scale
    optimise(params, data_cm2, cfg.rigid_steps,
             lr={"global_orient": 0.04 * k, "transl": 0.004 * k},
             schedule=_cosine(cfg.rigid_steps))
    params.frozen = set()
    optimise(params, full_energy, cfg.full_steps,
             lr={"global_orient": 0.02 * k, "transl": 0.002 * k, "hand_pose": 0.03 * k,
                 "betas": 0.05 * k},
             schedule=_cosine(cfg.full_steps))
    with torch.no_grad():
        out = hand(params.global_orient, params.hand_pose, params.betas, params.transl)
        chamfer, one_way = batch_targets.chamfer(out.vertices)
        score = chamfer * CM2_PER_M2
        if key_t is not None:
            score = score + cfg.keypoint_weight * CM2_PER_M2 * (
                out.joints - key_t).square().sum(-1).mean(1)
    g = len(points)
    best = score.reshape(g, inits).argmin(1) + torch.arange(g) * inits
    return FitOutput(params=params.select(best), vertices=out.vertices[best],
                     joints=out.joints[best], chamfer_m2=chamfer[best], fit_error_m=one_way[best])

