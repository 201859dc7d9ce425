"""One closed mesh prepared once for many metric queries (inside tests and distances).

The metrics of one object against many hands (every grasp of a request, before and
after refinement) share the object's AABB tree through :class:`Solid` instead of
rebuilding it per metric: build it with ``Solid(vertices, faces)`` and pass it as
``object_solid=`` to :func:`model.metrics.contact.contact_report`,
:func:`model.metrics.intersection.penetration_depth_cm` and
:func:`model.metrics.intersection.intersection_volume_cm3` (or
:func:`model.pipeline.evaluation.grasp_metrics`).

Inside tests use libigl's fast (hierarchical) generalised winding number, inside where
it exceeds 1/2; it agrees with the exact winding number except within a hair of the
surface, where every metric here is insensitive to the sign (contact counts points
within 2 mm on either side, depth and volume take what lies clearly inside). The winding
number's hierarchy is built once per solid, on the first inside test
(``igl.FastWindingNumberBVH``; ``igl.fast_winding_number`` rebuilt it on every call, ~45 ms
for a 20k-face hand, which made the hierarchical intersection volume, dozens of small
queries, most of a reconstruction's metrics time).
"""

from __future__ import annotations

import igl
import numpy as np
from numpy.typing import ArrayLike

from model.geometry.sdf import as_mesh, as_points

__all__ = ["Solid", "close_boundary_loops"]


def close_boundary_loops(vertices: ArrayLike, faces: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Cap every open boundary loop of a mesh with a triangle fan.

    Each loop gets one new vertex at its centroid; cap triangles are oriented
    consistently with the adjacent faces. A closed mesh is returned as is.

    Parameters
    ----------
    vertices : (v, 3) float, metres
    faces : (f, 3) int

    Returns
    -------
    vertices : (v + loops, 3) float64, metres
    faces : (f + cap faces, 3) int64
    """
    v, f = as_mesh(vertices, faces)
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    n = len(v)
    forward = directed[:, 0] * n + directed[:, 1]
    backward = directed[:, 1] * n + directed[:, 0]
    boundary = directed[~np.isin(forward, backward)]
    if len(boundary) == 0:
        return v, f
    next_vertex = dict(zip(boundary[:, 0].tolist(), boundary[:, 1].tolist(), strict=True))
    new_vertices = [v]
    new_faces = [f]
    visited: set[int] = set()
    for start in boundary[:, 0].tolist():
        if start in visited:
            continue
        loop = [start]
        visited.add(start)
        current = next_vertex.get(start)
        while current is not None and current != start and current not in visited:
            loop.append(current)
            visited.add(current)
            current = next_vertex.get(current)
        if current != start or len(loop) < 3:
            continue  # not a simple closed loop (non-manifold boundary): leave it open
        centre_id = n + len(new_vertices) - 1
        new_vertices.append(v[loop].mean(axis=0, keepdims=True))
        ring = np.asarray(loop, dtype=np.int64)
        # Boundary edge a->b belongs to an existing face; the cap uses b->a.
        cap = np.stack([np.roll(ring, -1), ring, np.full(len(ring), centre_id)], axis=1)
        new_faces.append(cap)
    return np.concatenate(new_vertices), np.concatenate(new_faces)


class Solid:
    """Inside test, unsigned and signed distance for one closed mesh (boundaries capped).

    Parameters
    ----------
    vertices : (V, 3) float, metres
    faces : (F, 3) int, outward-oriented; open boundary loops are capped with fans
    """

    def __init__(self, vertices: ArrayLike, faces: ArrayLike) -> None:
        self.vertices, self.faces = close_boundary_loops(vertices, faces)
        self.lower = self.vertices.min(axis=0)
        self.upper = self.vertices.max(axis=0)
        self._tree = igl.AABB()
        self._tree.init(self.vertices, self.faces)
        self._winding: object | None = None  # igl.FastWindingNumberBVH, built when first needed

    def distance(self, points: ArrayLike) -> np.ndarray:
        """Unsigned distance (n,) metres of ``points`` (n, 3) metres to the surface."""
        p = as_points(points)
        if len(p) == 0:
            return np.zeros(0)
        sq, _, _ = self._tree.squared_distance(self.vertices, self.faces, p)
        return np.sqrt(np.maximum(sq, 0.0))

    def contains(self, points: ArrayLike) -> np.ndarray:
        """Whether ``points`` (n, 3) metres lie inside, (n,) bool."""
        p = as_points(points)
        if len(p) == 0:
            return np.zeros(0, dtype=bool)
        if self._winding is None:
            tree = igl.FastWindingNumberBVH()
            tree.init(self.vertices, self.faces)
            self._winding = tree
        return np.asarray(self._winding.winding_number(p)) > 0.5  # type: ignore[attr-defined]

    def signed_distance(self, points: ArrayLike) -> np.ndarray:
        """Signed distance (n,) metres, negative inside."""
        p = as_points(points)
        d = self.distance(p)
        return np.where(self.contains(p), -d, d)
