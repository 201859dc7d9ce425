"""Test-time refinement of a fitted hand against the object (beyond the paper).

In the spirit of GraspTTA's test-time adaptation, but using only what the caller gave
us: the object point cloud and the network's own object field.

Object SDF (why this choice)
----------------------------
The penetration and contact terms need a signed distance to the object that is metric,
differentiable and valid a few centimetres away from the surface. The network's object
SDF is clamped at δ = 1 cm in training (no signal beyond it) and costs a decoder call
per hand vertex per step; the raw cloud gives exact, metric *unsigned* distances but no
inside/outside. So: magnitude from the cloud, sign from the network. Normals are
estimated by local PCA (12 neighbours) and each is oriented by evaluating the network's
object SDF 5 mm either side of its point (2 queries per cloud point, once per object);
where the network is not decisive the normal points away from the cloud centre. The
signed distance ``sign((x - p)·n) |x - p|`` (k = 4 nearest points, majority sign) is
sampled once per object on a grid (:class:`model.geometry.sdf.SDFGrid`, trilinear,
differentiable), so each refinement step costs one grid lookup. Marching cubes on that
grid also gives an object surface for metrics when the caller has no mesh.

Energy (per grasp, cm² scale): penetration of hand vertices, contact attraction of the
fingertip and palm pads that are already within ``contact_reach_m`` of the surface,
joint limits, pose prior, and a proximity term to the fit; bounded Adam steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray

from model.geometry.sdf import SDFGrid
from model.hand import HandModel
from model.pipeline.energy import (
    HandParameters,
    capsule_penetration,
    hand_capsules,
    joint_limit_penalty,
    optimise,
    pad_zones,
    penetration_energy,
    pose_prior,
    squeeze_fingers,
    zone_attraction,
)

CM2_PER_M2 = 1.0e4


@dataclass
class RefineConfig:
    """Settings of :func:`refine_hands`.

    Attributes
    ----------
    steps : Adam steps
    lr_scale : multiplies the Adam learning rates. 40 steps at 1.5x against 60 at 1x, 16
        test objects of the default dataset x 2 grasps (bundled checkpoint): contact 100 %
        both, volume 3.28 / 3.21 cm³, depth 0.19 / 0.18 cm, simulation 7.4 / 7.0 cm
        (± 4), in two thirds of the time
    push_out_iters : rounds of :func:`push_out` before the optimisation (0: none). A fit
        that sits centimetres inside the object is first translated out, by the shortest
        move along the depth-weighted SDF gradient of its penetrating vertices; bounded
        Adam steps of ~1 mm each could not undo 3 cm.
    push_out_margin_m : vertices deeper than this count as penetrating for the push-out
    contact_reach_m : a pad whose closest vertex is nearer than this (metres) is attracted
    contact_temperature_m : soft-min temperature of the pads' distance; the soft-min sits
        about ``T ln k`` below the true minimum of a k-vertex pad, so a small T is needed
        for the pads to reach the surface (2 mm leaves them ~3 mm off)
    capsule_weight : weight (cm²) of object cloud points inside the hand's bone capsules
        (:func:`model.pipeline.energy.hand_capsules`). The grid SDF cannot hold a wall
        thinner than its spacing (bowls, mugs: measured hands through 4 mm walls with
        5-29 cm³ of overlap and no grid penetration); the cloud's own points can.
    capsule_points : cloud points used by that term (seeded subset)
    squeeze_rounds, squeeze_step_rad, squeeze_reach_m, squeeze_depth_m : optional, after the
        snap: the dataset generator's GraspIt-style squeeze
        (:func:`model.pipeline.energy.squeeze_fingers`) against the same object SDF, each
        finger within ``squeeze_reach_m`` of the surface and not yet ``squeeze_depth_m``
        inside flexing by ``squeeze_step_rad`` per joint and round. Off (0 rounds): 16
        rounds on 20 unseen objects x 2 grasps left the simulation displacement at 4.8 cm
        and lost contact in 2 of 40 grasps (docs/MODEL_CARD.md, session 8).
    snap_gap_m, snap_target_m : after the optimisation, a hand whose nearest vertex is
        between ``snap_target_m`` and ``snap_gap_m`` from the object's cloud is moved to
        ``snap_target_m`` of it (:func:`snap_to_contact`); 0 disables
    grip_depth_m : the optimisation sees the object eroded by this much (pads are pulled to
        this depth inside the surface, penetration and the capsule term start below it).
        A rigid hand that only touches exerts no grip in the physics test (the object
        slides out between fingers that touch it); the dataset's accepted grasps sit
        ~2 mm deep. 2 mm against 0 (bundled v1.4, its grasp bank; 20 unseen procedural
        objects x 2, ``scripts/ab_refine.py``): simulation 3.41 -> 2.72 cm, held (< 2 cm)
        50 -> 65 %, depth 0.22 -> 0.35 cm, volume 2.81 -> 4.44 cm³ (medians 0.00 -> 0.81);
        on the small test split (20 x 2): simulation 4.08 -> 3.59 cm, volume 1.18 -> 1.60
        cm³, depth 0.15 -> 0.29 cm. 0 restores the touch-only refinement
    grip_pads_only : the erosion applies to the fingertip and palm pads (the contact
        zones) only; the rest of the hand keeps the true surface, and push-out and the
        capsule term are unchanged (False, default: the whole hand sees the eroded
        object). Pads only, 2 / 3 mm, same A/B: simulation 3.28 / 3.00 cm, volume 2.95 /
        3.46 cm³
    penetration_weight, contact_weight, proximity_weight, pose_weight, joint_limit_weight
        Weights; penetration, contact and proximity are in cm².
    """

    steps: int = 40
    lr_scale: float = 1.5
    push_out_iters: int = 3
    push_out_margin_m: float = 0.001
    contact_reach_m: float = 0.02
    contact_temperature_m: float = 0.0005
    penetration_weight: float = 30.0
    capsule_weight: float = 30.0
    capsule_points: int = 600
    snap_gap_m: float = 0.03
    snap_target_m: float = 0.001
    contact_weight: float = 3.0
    proximity_weight: float = 0.3
    pose_weight: float = 1.0e-3
    joint_limit_weight: float = 1.0
    squeeze_rounds: int = 0
    squeeze_step_rad: float = 0.02
    squeeze_reach_m: float = 0.02
    squeeze_depth_m: float = 0.0015
    grip_depth_m: float = 0.002
    grip_pads_only: bool = False


class CloudSDF:
    """Signed distance to an object given as a point cloud, sampled on a grid (metres).

    Parameters
    ----------
    points : (N, 3) metres, the object surface samples
    normals : (N, 3) unit outward normals (oriented)
    resolution : grid samples along the longest side
    padding_m : margin around the cloud's box, metres
    """

    def __init__(self, points: ArrayLike, normals: ArrayLike, resolution: int = 56,
                 padding_m: float = 0.04) -> None:
        from scipy.spatial import cKDTree

        self.points = np.asarray(points, np.float64)
        self.normals = np.asarray(normals, np.float64)
        lo = self.points.min(0) - padding_m
        hi = self.points.max(0) + padding_m
        spacing = float((hi - lo).max()) / (resolution - 1)
        shape = np.maximum(np.ceil((hi - lo) / spacing).astype(int) + 1, 2)
        axes = [lo[d] + spacing * np.arange(shape[d]) for d in range(3)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        values = self._signed_distance(cKDTree(self.points), grid)
        self.grid = SDFGrid(torch.as_tensor(values.reshape(tuple(shape)), dtype=torch.float32),
                            torch.as_tensor(lo, dtype=torch.float32), spacing)

    def _signed_distance(self, tree: object, x: NDArray[np.float64], k: int = 4
                         ) -> NDArray[np.float64]:
        # As many query threads as torch uses (the caller's thread budget).
        dist, idx = tree.query(x, k=k, workers=max(1, torch.get_num_threads()))  # type: ignore[attr-defined]
        side = np.einsum("nkd,nkd->nk", x[:, None, :] - self.points[idx], self.normals[idx])
        sign = np.where(np.sign(side).sum(1) < 0, -1.0, 1.0)
        return sign * dist[:, 0]

    def __call__(self, points: torch.Tensor) -> torch.Tensor:
        """(B, N, 3) metres -> (B, N) signed distance, metres (differentiable)."""
        return self.grid(points)

    def inside_points(self) -> NDArray[np.float64]:
        """The grid's sample points with a negative distance (inside the object), (K, 3)
        metres."""
        values = self.grid.values.numpy()
        index = np.argwhere(values < 0)
        return self.grid.origin.double().numpy() + self.grid.spacing * index.astype(np.float64)

    def surface_mesh(self) -> tuple[NDArray[np.float32], NDArray[np.int32]]:
        """Zero level set of the grid (marching cubes): an object mesh for the metrics and
        the Generator's hold test, metres. Computed once per instance (the grid is fixed)."""
        cached = getattr(self, "_surface", None)
        if cached is not None:
            return cached
        from skimage.measure import marching_cubes

        from model.geometry.meshing import largest_component

        values = self.grid.values.numpy()
        if not (values < 0).any():
            self._surface = (np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32))
            return self._surface
        verts, faces, _, _ = marching_cubes(values, 0.0, spacing=(self.grid.spacing,) * 3,
                                            gradient_direction="descent")
        verts = verts + self.grid.origin.numpy()
        verts, faces = largest_component(verts, faces)
        self._surface = (verts.astype(np.float32), faces.astype(np.int32))
        return self._surface


def estimate_normals(points: ArrayLike, k: int = 12) -> NDArray[np.float64]:
    """Unoriented unit normals (N, 3) by PCA of each point's ``k`` nearest neighbours."""
    from scipy.spatial import cKDTree

    pts = np.asarray(points, np.float64)
    k = min(k, len(pts))
    _, idx = cKDTree(pts).query(pts, k=k)
    nbrs = pts[idx] - pts[idx].mean(1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", nbrs, nbrs)
    _, vecs = np.linalg.eigh(cov)
    return vecs[:, :, 0]


def free_lengths(points: ArrayLike, normals: ArrayLike, lateral_m: float | None = None,
                 min_along_m: float = 0.0015, chunk: int = 256
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """How far each point sees along ``+n`` and ``-n`` before the cloud blocks the view.

    A cloud point ``q`` blocks the ray from ``p`` along ``±n`` when it lies within
    ``lateral_m`` of the ray's line and more than ``min_along_m`` along it (the point's
    own surface patch lies in its tangent plane and is skipped). The outward side of a
    surface sees farther: on a thin wall (a bowl, a mug) the inward ray meets the wall's
    other face a few millimetres away while the outward one crosses the cavity or leaves;
    on a solid the inward ray meets the far side. Exact over all pairs, in chunks, from
    two float32 products per chunk (|q - p|² = |q|² + |p|² - 2 q·p, along = q·n - p·n):
    9M pairs of a 3,000-point cloud in ~30 ms.

    Parameters
    ----------
    points, normals : (N, 3) metres / unit (sign arbitrary)
    lateral_m : ray radius; default 1.5 x the median nearest-neighbour spacing

    Returns
    -------
    plus, minus : (N,) metres, ``inf`` where nothing blocks
    """
    pts = np.asarray(points, np.float64)
    if lateral_m is None:
        from scipy.spatial import cKDTree

        lateral_m = 1.5 * float(np.median(cKDTree(pts).query(pts, k=2)[0][:, 1]))
    q = torch.as_tensor(pts, dtype=torch.float32)
    nrm = torch.as_tensor(np.asarray(normals), dtype=torch.float32)
    q2 = q.square().sum(1)
    plus = np.full(len(pts), np.inf)
    minus = np.full(len(pts), np.inf)
    inf = torch.tensor(float("inf"))
    for start in range(0, len(pts), chunk):
        p, n = q[start:start + chunk], nrm[start:start + chunk]
        along = n @ q.T - (p * n).sum(1, keepdim=True)  # (c, N)
        dist2 = q2[None, :] + q2[start:start + chunk, None] - 2.0 * (p @ q.T)
        near = (dist2 - along.square()) < lateral_m ** 2
        plus[start:start + chunk] = torch.where(near & (along > min_along_m), along,
                                                inf).amin(1).double().numpy()
        minus[start:start + chunk] = torch.where(near & (along < -min_along_m), -along,
                                                 inf).amin(1).double().numpy()
    return plus, minus


def orient_normals(points: ArrayLike, normals: ArrayLike,
                   object_sdf: object | None = None, offset_m: float = 0.005
                   ) -> NDArray[np.float64]:
    """Flip normals to point outward.

    Parameters
    ----------
    points, normals : (N, 3), metres / unit
    object_sdf : callable, optional
        ``(M, 3) metres -> (M,) signed distance`` (e.g. the network's object SDF); the
        normal is flipped when the field is lower ``offset_m`` along it than against it.
        Where the difference is under a tenth of ``offset_m`` (or without a field) the
        normal points away from the cloud centre.
    """
    pts = np.asarray(points, np.float64)
    nrm = np.asarray(normals, np.float64).copy()
    outward = pts - pts.mean(0)
    sign = np.where((outward * nrm).sum(1) < 0, -1.0, 1.0)
    # Visibility first: the outward side sees at least twice as far (see free_lengths).
    from scipy.spatial import cKDTree

    k = min(16, len(pts))
    dist, idx = cKDTree(pts).query(pts, k=k)  # also the neighbour vote's, below
    plus, minus = free_lengths(pts, nrm, 1.5 * float(np.median(dist[:, min(1, k - 1)])))
    seen = np.where(plus > 2 * minus, 1.0, np.where(minus > 2 * plus, -1.0, 0.0))
    # The field decides only where visibility could not (``seen == 0``; elsewhere ``seen``
    # wins below), so only those points are queried (a 3,000-point cloud: ~60 % fewer).
    unseen = np.flatnonzero(seen == 0)
    if object_sdf is not None and len(unseen):
        p, n = pts[unseen], nrm[unseen]
        values = np.asarray(object_sdf(np.concatenate([p + offset_m * n, p - offset_m * n])),
                            np.float64)  # type: ignore[operator]
        diff = values[: len(unseen)] - values[len(unseen):]
        decisive = np.abs(diff) > 0.1 * offset_m
        sign[unseen] = np.where(decisive, np.sign(diff), sign[unseen])
    sign = np.where(seen != 0, seen, sign)
    # Points that could not tell take the majority of the neighbours that could, on the
    # same sheet of surface (nearly in the point's tangent plane, so not the far face of
    # a thin wall); with none, the network's or the centroid's sign above.
    rel = pts[idx] - pts[:, None, :]
    off_plane = np.abs(np.einsum("nkd,nd->nk", rel, nrm))
    same_sheet = off_plane < 0.12 * np.linalg.norm(rel, axis=2) + 0.0005
    align = np.sign(np.einsum("nkd,nd->nk", nrm[idx], nrm)) * same_sheet
    vote = (align * seen[idx]).sum(1)
    sign = np.where(seen != 0, seen, np.where(vote != 0, np.sign(vote), sign))
    return nrm * sign[:, None]


def contact_zones(hand: HandModel, pad_radius_m: float = 0.015) -> list[torch.Tensor]:
    """Vertex sets of the five fingertip pads and the palm pad, (k,) int64 each.

    A fingertip pad: vertices of that finger within ``pad_radius_m`` of its tip vertex
    (rest hand). The palm pad: palm vertices on the palm side (rest frame −y, the back of
    the hand is +y) in the half nearer the fingers.
    """
    with torch.no_grad():
        rest = hand().vertices[0].numpy()
    parts = np.asarray(hand.vertex_parts)
    zones = []
    for finger, tip in zip(range(1, 6), hand.tip_vertex_ids, strict=True):
        near = np.linalg.norm(rest - rest[int(tip)], axis=1) < pad_radius_m
        zones.append(torch.as_tensor(np.flatnonzero(near & (parts == finger))))
    palm = parts == 0
    y_mid = np.median(rest[palm, 1])
    x_mid = np.median(rest[palm, 0])
    zones.append(torch.as_tensor(np.flatnonzero(palm & (rest[:, 1] < y_mid) & (rest[:, 0] > x_mid))))
    return [z for z in zones if len(z)]


def push_out(vertices: torch.Tensor, object_sdf: object, iters: int = 3,
             margin_m: float = 0.001, search_steps: int = 10,
             max_shift_m: float = 0.08) -> torch.Tensor:
    """Shortest rigid translations (B, 3) metres that move hands out of the object.

    Each of at most ``iters`` rounds picks the direction of the depth-weighted mean SDF
    gradient (outward) of the vertices deeper than ``margin_m``, then finds by bisection
    the smallest move along it that leaves no vertex deeper than ``margin_m`` (the upper
    end doubles, at most 4 times, until it clears). A hand with no such vertex stays, so
    a hand touching the object keeps touching it. A move longer than ``max_shift_m``
    (the deepest measured fits were ~3.5 cm in) is not made: it means the SDF is wrong
    there (a cloud SDF's sign errors in a bowl's cavity sent hands 10-20 cm away). Cost:
    one SDF lookup with gradient and about ``search_steps + 5`` without per round.

    Parameters
    ----------
    vertices : (B, V, 3) metres, the object SDF's frame
    object_sdf : callable ``(B, N, 3) metres -> (B, N) metres``, differentiable
    """
    def deepest(points: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return torch.relu(-object_sdf(points)).amax(1)  # type: ignore[operator]

    shift = torch.zeros(vertices.shape[0], 3, dtype=vertices.dtype)
    base = vertices.detach()
    for _ in range(max(0, int(iters))):
        moved = (base + shift[:, None, :]).requires_grad_(True)
        sdf = object_sdf(moved)  # type: ignore[operator]
        (grad,) = torch.autograd.grad(sdf.sum(), moved)
        with torch.no_grad():
            depth = torch.relu(-sdf.detach() - margin_m)  # (B, V)
            todo = (depth > 0).any(1)
            if not bool(todo.any()):
                break
            direction = (grad * depth[..., None]).sum(1)
            direction = direction / direction.norm(dim=1, keepdim=True).clamp_min(1e-12)
            direction = direction * todo[:, None]
            start = base + shift[:, None, :]

            def clear(t: torch.Tensor, start: torch.Tensor = start,
                      direction: torch.Tensor = direction) -> torch.Tensor:
                return deepest(start + (t[:, None] * direction)[:, None, :]) <= margin_m

            lo = torch.zeros(len(base), dtype=base.dtype)
            hi = depth.amax(1) + margin_m
            ok = clear(hi)
            for _ in range(4):  # grow the upper end until it clears
                if bool(ok.all()):
                    break
                hi = torch.where(ok, hi, 2 * hi)
                ok = clear(hi)
            for _ in range(max(1, int(search_steps))):
                mid = 0.5 * (lo + hi)
                good = clear(mid)
                hi = torch.where(good & ok, mid, hi)
                lo = torch.where(good & ok, lo, mid)
            step = torch.where(hi + shift.norm(dim=1) <= max_shift_m, hi, torch.zeros_like(hi))
            shift = shift + direction * step[:, None]
            if not bool((step > 0).any()):
                break
    return shift.detach()


def refine_hands(hand: HandModel, params: HandParameters, object_sdf: object,
                 config: RefineConfig | None = None) -> tuple[HandParameters, torch.Tensor]:
    """Refine a batch of fitted hands against one object SDF.

    Parameters
    ----------
    hand : HandModel
    params : HandParameters, (B, ·), metres, the object's frame
    object_sdf : callable ``(B, N, 3) metres -> (B, N) metres`` (e.g. :class:`CloudSDF`)
    config : RefineConfig, optional

    Returns
    -------
    params : HandParameters, refined (B, ·)
    energy : (B,) energy at the end of the optimisation (before the snap to contact)
    """
    cfg = config or RefineConfig()
    start = params.detach()
    work = params.detach()
    with torch.no_grad():
        fit_vertices = hand(start.global_orient, start.hand_pose, start.betas,
                            start.transl).vertices
    zones = contact_zones(hand)
    grip_all = 0.0 if cfg.grip_pads_only else float(cfg.grip_depth_m)
    grip = torch.full((hand.num_vertices,), grip_all)
    if cfg.grip_pads_only and cfg.grip_depth_m:
        grip[torch.cat(zones)] = float(cfg.grip_depth_m)
    shift = push_out(fit_vertices, object_sdf, cfg.push_out_iters,
                     cfg.push_out_margin_m + grip_all)
    work.transl = (work.transl + shift).contiguous()
    fit_vertices = fit_vertices + shift[:, None, :]  # the proximity term anchors here
    with torch.no_grad():
        sdf0 = object_sdf(fit_vertices) + grip  # type: ignore[operator]
    zone_index, zone_mask = pad_zones(zones)
    # Only pads already near the surface are pulled: the fit decides which fingers grasp.
    active = torch.stack([sdf0[:, z].abs().min(1).values < cfg.contact_reach_m for z in zones],
                         1).float()
    axes = torch.as_tensor(hand.joint_axes, dtype=torch.float32) if hand.joint_axes is not None else None
    limits = (torch.as_tensor(hand.joint_limits, dtype=torch.float32)
              if hand.joint_limits is not None else None)
    mean = hand.hands_mean.detach().float()
    comps = hand.hands_components.detach().float()
    cloud = getattr(object_sdf, "points", None)
    caps = None
    if cloud is not None and cfg.capsule_weight > 0 and len(cloud):
        rng = np.random.default_rng(0)
        pick = rng.choice(len(cloud), min(cfg.capsule_points, len(cloud)), replace=False)
        cloud_t = torch.as_tensor(np.asarray(cloud)[np.sort(pick)], dtype=torch.float32)
        seg_a, seg_b, radii = hand_capsules(hand)
        caps = (seg_a, seg_b, (radii - grip_all).clamp_min(0.0),
                cloud_t[None].expand(len(start.transl), -1, -1))

    def energy(p: HandParameters) -> torch.Tensor:
        out = hand(p.global_orient, p.hand_pose, p.betas, p.transl)
        verts = out.vertices
        sdf = object_sdf(verts) + grip  # type: ignore[operator]
        e = cfg.penetration_weight * CM2_PER_M2 * penetration_energy(sdf) / math.sqrt(sdf.shape[1])
        if caps is not None:
            a, b, r, pts = caps
            e = e + cfg.capsule_weight * CM2_PER_M2 * capsule_penetration(
                pts, out.joints[:, a], out.joints[:, b], r) / math.sqrt(pts.shape[1])
        contact = zone_attraction(sdf, zone_index, zone_mask, cfg.contact_temperature_m)
        e = e + cfg.contact_weight * CM2_PER_M2 * (contact * active).sum(1)
        e = e + cfg.proximity_weight * CM2_PER_M2 * (verts - fit_vertices).square().sum(-1).mean(1)
        e = e + cfg.pose_weight * pose_prior(p.hand_pose, mean, comps)
        if axes is not None and limits is not None:
            e = e + cfg.joint_limit_weight * joint_limit_penalty(p.hand_pose, axes, limits)
        return e

    work.frozen = {"betas"}
    final = optimise(work, energy, cfg.steps,
                     lr={"global_orient": 0.01 * cfg.lr_scale, "transl": 0.001 * cfg.lr_scale,
                         "hand_pose": 0.02 * cfg.lr_scale},
                     schedule=lambda step: 1.0 - 0.8 * step / max(cfg.steps, 1))
    if cloud is not None and cfg.snap_gap_m > 0 and len(cloud):
        with torch.no_grad():
            verts = hand(work.global_orient, work.hand_pose, work.betas, work.transl).vertices
        work.transl = (work.transl + snap_to_contact(verts, np.asarray(cloud), cfg.snap_gap_m,
                                                     cfg.snap_target_m)).contiguous()
    if cfg.squeeze_rounds > 0:
        squeeze_fingers(hand, work, object_sdf, cfg.squeeze_step_rad,  # type: ignore[arg-type]
                        cfg.squeeze_rounds, cfg.squeeze_reach_m, cfg.squeeze_depth_m)
    return work, final


def snap_to_contact(vertices: torch.Tensor, cloud: NDArray[np.float64], max_gap_m: float = 0.03,
                    target_m: float = 0.001) -> torch.Tensor:
    """Translations (B, 3) metres that bring hands that float off the object back to it.

    Distances to the object's own cloud points (exact, unlike a grid SDF, whose sign
    errors can show a hand as touching while it is 1-2 cm off). A hand whose nearest
    vertex is farther than ``target_m`` but within ``max_gap_m`` of the cloud moves
    straight toward that nearest cloud point, by the gap less ``target_m``; no vertex
    moves farther than its own distance to the cloud, so none passes through a cloud
    point.

    Parameters
    ----------
    vertices : (B, V, 3) metres, the cloud's frame
    cloud : (N, 3) metres, object surface points
    """
    from scipy.spatial import cKDTree

    tree = cKDTree(cloud)
    shift = torch.zeros(vertices.shape[0], 3, dtype=vertices.dtype)
    for b, v in enumerate(vertices.detach().numpy().astype(np.float64)):
        dist, idx = tree.query(v)
        k = int(np.argmin(dist))
        gap = float(dist[k])
        if target_m < gap <= max_gap_m:
            direction = (cloud[idx[k]] - v[k]) / gap
            shift[b] = torch.as_tensor(direction * (gap - target_m), dtype=vertices.dtype)
    return shift
