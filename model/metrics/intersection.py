"""Hand-object interpenetration: intersection volume (cm³) and depth (cm).

Definitions (Grasping Field §4 and appendix C, after Hasson et al. 2019):

- **Intersection volume (cm³)**: both meshes are voxelised *solid* on one
  shared grid (the world lattice of :mod:`model.geometry.voxels`, voxel
  centres at ``(k + 1/2) * pitch``); the volume is the number of voxels whose
  centre lies inside both meshes times ``pitch³``. The paper uses a 0.5 cm
  pitch; pass ``pitch_m=0.001`` for the finer 1 mm figure.
- **Intersection depth (cm)**: the largest distance from a hand surface
  point lying inside the object to the object surface; 0 when no hand
  surface point is inside. Hand surface points are the hand vertices plus
  dense area-uniform surface samples (seeded), so a flat hand face cutting
  into the object counts even where no vertex does.

Inside tests use the generalised winding number, so a hand that is open at
the wrist (MANO) still works; for the volume, open boundary loops are
additionally capped with a fan (the paper seals MANO's wrist the same way)
so that the inside region is bounded by the surface, which the fast
octree-style pruning below relies on.

Speed: only the overlap of the two bounding boxes is gridded, and it is
processed in blocks, coarse to fine. A block whose centre is farther than
the block's radius from a mesh surface lies entirely on one side of it
(distances are 1-Lipschitz), so it is dropped (outside either mesh), counted
whole (inside both) or split; only voxels near both surfaces are tested one
by one. The count is exactly that of testing every voxel centre.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from model.geometry.sampling import sample_surface
from model.geometry.sdf import as_mesh
from model.geometry.voxels import grid_for_bounds
from model.metrics.solid import Solid, close_boundary_loops

__all__ = [
    "close_boundary_loops",
    "hand_surface_points",
    "intersection_volume_cm3",
    "penetration_depth_cm",
]

_CM_PER_M = 100.0
_CM3_PER_M3 = 1e6
_TOP_BLOCK = 32  # voxels per block edge at the coarsest level (a power of two)
_LEAF_BLOCK = 1  # voxels are tested one by one only inside blocks of this edge


_CHILD_OFFSETS = np.indices((2, 2, 2)).reshape(3, -1).T  # (8, 3)


def _count_inside_all(
    solids: list[Solid], origin: np.ndarray, shape: tuple[int, int, int], pitch: float
) -> int:
    """Number of lattice voxel centres in ``shape`` that are inside every solid."""
    n = np.asarray(shape, dtype=np.int64)
    size = _TOP_BLOCK
    while size > _LEAF_BLOCK and size // 2 >= n.max():
        size //= 2  # no point in blocks much larger than the grid
    axes = [np.arange(0, int(k), size) for k in n]
    starts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    # undecided[i, k]: block i may be partly outside solid k.
    undecided = np.ones((len(starts), len(solids)), dtype=bool)
    total = 0
    while size > _LEAF_BLOCK and len(starts):
        ends = np.minimum(starts + size, n)
        counts = ends - starts
        centres = origin + 0.5 * (starts + ends - 1) * pitch
        radius = pitch * np.sqrt(np.sum(((counts - 1) / 2.0) ** 2, axis=1))
        keep = np.ones(len(starts), dtype=bool)
        for k, solid in enumerate(solids):
            query = np.flatnonzero(keep & undecided[:, k])
            if len(query) == 0:
                continue
            far = query[solid.distance(centres[query]) > radius[query]]
            inside = solid.contains(centres[far])
            keep[far[~inside]] = False
            undecided[far[inside], k] = False
        whole = keep & ~undecided.any(axis=1)
        total += int(np.prod(counts[whole], axis=1).sum())
        split = keep & undecided.any(axis=1)
        half = size // 2
        children = (starts[split][:, None, :] + half * _CHILD_OFFSETS[None]).reshape(-1, 3)
        child_undecided = np.repeat(undecided[split], len(_CHILD_OFFSETS), axis=0)
        valid = np.all(children < n, axis=1)
        starts, undecided, size = children[valid], child_undecided[valid], half
    if len(starts) == 0:
        return total
    # Leaf blocks: every voxel centre, each tested against the solids still undecided.
    offsets = np.indices((size, size, size)).reshape(3, -1).T
    voxels = (starts[:, None, :] + offsets[None]).reshape(-1, 3)
    voxel_undecided = np.repeat(undecided, len(offsets), axis=0)
    valid = np.all(voxels < n, axis=1)
    voxels, voxel_undecided = voxels[valid], voxel_undecided[valid]
    inside = np.ones(len(voxels), dtype=bool)
    for k, solid in enumerate(solids):
        query = np.flatnonzero(inside & voxel_undecided[:, k])
        if len(query):
            inside[query] = solid.contains(origin + voxels[query] * pitch)
    return total + int(inside.sum())


def intersection_volume_cm3(
    hand_vertices: ArrayLike,
    hand_faces: ArrayLike,
    object_vertices: ArrayLike,
    object_faces: ArrayLike,
    pitch_m: float = 0.005,
    object_solid: Solid | None = None,
) -> float:
    """Volume inside both the hand and the object, by solid voxelisation, cm³.

    Parameters
    ----------
    hand_vertices : (V, 3) float, metres
    hand_faces : (F, 3) int
        May be open at the wrist (boundary loops are capped).
    object_vertices : (n, 3) float, metres
    object_faces : (m, 3) int
    pitch_m : float, metres
        Voxel edge; 0.005 (paper) or 0.001.
    object_solid : Solid, optional
        The object mesh already prepared (:class:`model.metrics.solid.Solid` of the same
        vertices and faces), shared across calls.

    Returns
    -------
    float
        Number of voxel centres inside both meshes times ``pitch³``, cm³.
    """
    pitch = float(pitch_m)
    if not (pitch > 0.0 and np.isfinite(pitch)):
        raise ValueError(f"pitch_m must be a positive number of metres, got {pitch_m}")
    hand_v, hand_f = as_mesh(hand_vertices, hand_faces)
    obj_v, obj_f = as_mesh(object_vertices, object_faces)
    lower = np.maximum(hand_v.min(axis=0), obj_v.min(axis=0))
    upper = np.minimum(hand_v.max(axis=0), obj_v.max(axis=0))
    if np.any(upper <= lower):
        return 0.0
    origin, shape = grid_for_bounds(np.stack([lower, upper]), pitch)
    if 0 in shape:
        return 0.0
    # The object first: it is usually the simpler solid and prunes more.
    solids = [object_solid or Solid(obj_v, obj_f), Solid(hand_v, hand_f)]
    count = _count_inside_all(solids, origin, shape, pitch)
    return count * pitch**3 * _CM3_PER_M3


def hand_surface_points(
    hand_vertices: ArrayLike, hand_faces: ArrayLike, n_samples: int = 10_000, seed: int = 0
) -> np.ndarray:
    """Hand vertices plus ``n_samples`` area-uniform surface samples.

    Parameters
    ----------
    hand_vertices : (V, 3) float, metres
    hand_faces : (F, 3) int
    n_samples : int
    seed : int

    Returns
    -------
    (V + n_samples, 3) float64, metres
    """
    v, f = as_mesh(hand_vertices, hand_faces)
    if n_samples <= 0:
        return v
    samples, _, _ = sample_surface(v, f, n_samples, seed)
    return np.concatenate([v, samples])


def penetration_depth_cm(
    hand_vertices: ArrayLike,
    hand_faces: ArrayLike,
    object_vertices: ArrayLike,
    object_faces: ArrayLike,
    n_samples: int = 10_000,
    seed: int = 0,
    object_solid: Solid | None = None,
) -> float:
    """Deepest hand surface point inside the object, cm.

    Parameters
    ----------
    hand_vertices : (V, 3) float, metres
    hand_faces : (F, 3) int
    object_vertices : (n, 3) float, metres
    object_faces : (m, 3) int
        Closed object surface (inside/outside by winding number).
    n_samples : int
        Hand surface samples added to the hand vertices.
    seed : int
        Seed of the surface samples; same seed, same result.
    object_solid : Solid, optional
        The object mesh already prepared (same vertices and faces), shared across calls.

    Returns
    -------
    float
        ``max(0, -min signed distance of hand surface points to the object)``, cm: the
        distance to the surface of the hand points inside the object (fast winding
        number), the farthest one.
    """
    points = hand_surface_points(hand_vertices, hand_faces, n_samples, seed)
    obj_v, obj_f = as_mesh(object_vertices, object_faces)
    lower, upper = obj_v.min(axis=0), obj_v.max(axis=0)
    near = np.all((points >= lower) & (points <= upper), axis=1)  # cheap pre-filter
    if not near.any():
        return 0.0
    solid = object_solid or Solid(obj_v, obj_f)
    candidates = points[near]
    inside = candidates[solid.contains(candidates)]
    if len(inside) == 0:
        return 0.0
    return float(solid.distance(inside).max() * _CM_PER_M)
