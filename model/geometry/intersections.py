"""Triangle-mesh self-intersection test (vectorised, numpy + scipy KD-tree).

Used to check that the hand mesh does not fold into itself when a joint
bends, and by tests. Coplanar overlapping triangles are not reported (they
do not occur on skinned meshes in practice).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def _segments_hit_triangles(p0: np.ndarray, p1: np.ndarray, a: np.ndarray, b: np.ndarray,
                            c: np.ndarray, eps: float = 1e-12) -> np.ndarray:
    """Whether segments ``p0 -> p1`` (n, 3) cross triangles ``(a, b, c)`` (n, 3) each."""
    d = p1 - p0
    e1, e2 = b - a, c - a
    h = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, h)
    ok = np.abs(det) > eps
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = p0 - a
    u = inv * np.einsum("ij,ij->i", s, h)
    q = np.cross(s, e1)
    v = inv * np.einsum("ij,ij->i", d, q)
    t = inv * np.einsum("ij,ij->i", e2, q)
    return ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= 0) & (t <= 1)


def self_intersecting_faces(vertices: np.ndarray, faces: np.ndarray,
                            face_subset: np.ndarray | None = None) -> np.ndarray:
    """Pairs of faces that intersect each other.

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int
    face_subset : optional (k,) int, only test pairs with at least one face in it

    Returns
    -------
    (m, 2) int64 face index pairs (i < j) whose triangles intersect; pairs that
    share a vertex are skipped (adjacent faces always touch).
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    tri = v[f]
    centroids = tri.mean(axis=1)
    radius = np.linalg.norm(tri - centroids[:, None], axis=2).max()
    pairs = cKDTree(centroids).query_pairs(2.0 * radius, output_type="ndarray")
    if face_subset is not None:
        mask = np.zeros(len(f), dtype=bool)
        mask[np.asarray(face_subset)] = True
        pairs = pairs[mask[pairs[:, 0]] | mask[pairs[:, 1]]]
    if len(pairs) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    fa, fb = f[pairs[:, 0]], f[pairs[:, 1]]
    shared = (fa[:, :, None] == fb[:, None, :]).any(axis=(1, 2))
    pairs = pairs[~shared]
    ta, tb = tri[pairs[:, 0]], tri[pairs[:, 1]]
    hit = np.zeros(len(pairs), dtype=bool)
    for x, y in ((ta, tb), (tb, ta)):
        for i, j in ((0, 1), (1, 2), (2, 0)):
            hit |= _segments_hit_triangles(x[:, i], x[:, j], y[:, 0], y[:, 1], y[:, 2])
    return pairs[hit]
