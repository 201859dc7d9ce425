"""Signed distance to triangle meshes: exact queries and a differentiable grid.

This is the project's one place where a signed distance is computed.

Sign convention: negative inside, positive outside. Units: metres.

Exact queries use libigl's AABB tree for the closest point and one of two
sign rules:

``"pseudonormal"`` (default)
    Angle-weighted pseudonormal of the closest feature (face, edge or vertex;
    Baerentzen & Aanaes 2005). Exact for watertight, consistently oriented
    meshes and the fastest option: measured on a 2,048-face capsule with one
    thread, ``igl.signed_distance`` runs at ~330k points/s with pseudonormals
    against ~140k (fast winding number) and ~170k (exact winding number).
    The normals are precomputed once per :class:`MeshSDF`, so repeated small
    queries (a hand's 778 vertices) skip the tree build and normal set-up
    that ``igl.signed_distance`` redoes on each call (~2 ms per call).
``"winding_number"``
    Inside where the generalised winding number exceeds 1/2 (Jacobson et al.
    2013). Slower, but robust for meshes with holes, such as a hand that is
    open at the wrist.

:class:`SDFGrid` samples the exact SDF once on a regular grid and evaluates
it by trilinear interpolation in torch, differentiably with respect to the
query points; grasp synthesis uses it to penalise penetration thousands of
times per object.
"""

from __future__ import annotations

from typing import Literal

import igl
import numpy as np
import torch

__all__ = [
    "MeshSDF",
    "SDFGrid",
    "SignType",
    "as_mesh",
    "as_points",
    "closest_surface",
    "signed_distance",
]

SignType = Literal["pseudonormal", "winding_number"]

# Queries are processed in chunks so that temporaries stay small (a few MB).
_CHUNK = 1 << 16
# Barycentric coordinates below this are treated as zero when deciding
# whether the closest point lies on a face, an edge or a vertex.
_BARY_EPS = 1e-7


def as_points(points: np.ndarray, name: str = "points") -> np.ndarray:
    """Validate a point array and return it as contiguous float64.

    Parameters
    ----------
    points : (n, 3) array-like of float, metres
    name : str
        Used in error messages.

    Returns
    -------
    (n, 3) float64, C-contiguous

    Raises
    ------
    ValueError
        If the shape is not (n, 3) or any value is NaN or infinite.
    """
    array = np.asarray(points, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return np.ascontiguousarray(array)


def as_mesh(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Validate a triangle mesh and return (float64 vertices, int64 faces).

    Parameters
    ----------
    vertices : (v, 3) array-like of float, metres
    faces : (f, 3) array-like of int
        Vertex indices, counter-clockwise seen from outside.

    Returns
    -------
    vertices : (v, 3) float64, C-contiguous
    faces : (f, 3) int64, C-contiguous

    Raises
    ------
    ValueError
        On bad shapes, NaN vertices, an empty mesh or out-of-range indices.
    """
    v = as_points(vertices, "vertices")
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"faces must have shape (f, 3), got {f.shape}")
    if len(f) == 0 or len(v) == 0:
        raise ValueError("mesh has no faces or no vertices")
    if not np.issubdtype(f.dtype, np.integer):
        if not np.all(np.mod(f, 1) == 0):
            raise ValueError("faces must contain integer vertex indices")
    f = np.ascontiguousarray(f, dtype=np.int64)
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"face indices must lie in [0, {len(v) - 1}]")
    return v, f


def _unit(vectors: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(vectors, axis=-1, keepdims=True)
    return vectors / np.where(norm > 0.0, norm, 1.0)


class MeshSDF:
    """Exact signed distance to one triangle mesh, for repeated queries.

    Builds the AABB tree and (for the pseudonormal sign) the face, edge and
    vertex pseudonormals once.

    Parameters
    ----------
    vertices : (v, 3) float, metres
    faces : (f, 3) int
        Consistently oriented (outward, counter-clockwise) triangles.
    sign_type : {"pseudonormal", "winding_number"}
        See the module docstring. Use ``"winding_number"`` for meshes with
        holes.

    Examples
    --------
    >>> sdf = MeshSDF(vertices, faces)
    >>> distances = sdf(points)                       # (n,) metres
    >>> distances, face_ids, closest = sdf.query(points)
    """

    def __init__(
        self, vertices: np.ndarray, faces: np.ndarray, sign_type: SignType = "pseudonormal"
    ) -> None:
        if sign_type not in ("pseudonormal", "winding_number"):
            raise ValueError(
                f"sign_type must be 'pseudonormal' or 'winding_number', got {sign_type!r}"
            )
        self.vertices, self.faces = as_mesh(vertices, faces)
        self.sign_type: SignType = sign_type
        self._tree = igl.AABB()
        self._tree.init(self.vertices, self.faces)
        if sign_type == "pseudonormal":
            self._precompute_pseudonormals()

    def _precompute_pseudonormals(self) -> None:
        v, f = self.vertices, self.faces
        corners = v[f]  # (f, 3, 3): face, corner, xyz
        face_normals = _unit(
            np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        )

        # Vertex pseudonormal: face normals weighted by the incident angle.
        vertex_normals = np.zeros_like(v)
        for k in range(3):
            e1 = _unit(corners[:, (k + 1) % 3] - corners[:, k])
            e2 = _unit(corners[:, (k + 2) % 3] - corners[:, k])
            angle = np.arccos(np.clip(np.einsum("ij,ij->i", e1, e2), -1.0, 1.0))
            np.add.at(vertex_normals, f[:, k], face_normals * angle[:, None])

        # Edge pseudonormal: sum of the (one or two) adjacent face normals.
        # Local edge k of a face is the one opposite its corner k.
        a = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
        b = np.concatenate([f[:, 2], f[:, 0], f[:, 1]])
        keys = np.minimum(a, b) * len(v) + np.maximum(a, b)
        _, edge_ids = np.unique(keys, return_inverse=True)
        n_edges = int(edge_ids.max()) + 1
        stacked = np.tile(face_normals, (3, 1))
        edge_sum = np.stack(
            [np.bincount(edge_ids, weights=stacked[:, c], minlength=n_edges) for c in range(3)],
            axis=1,
        )
        # (f, 3 local edges, 3 xyz)
        self._face_normals = face_normals
        self._face_edge_normals = edge_sum[edge_ids].reshape(3, len(f), 3).transpose(1, 0, 2)
        self._vertex_normals = vertex_normals

    def _pseudonormal_sign(
        self, points: np.ndarray, face_ids: np.ndarray, closest: np.ndarray
    ) -> np.ndarray:
        tri_vertices = self.faces[face_ids]
        p0, p1, p2 = (self.vertices[tri_vertices[:, k]] for k in range(3))
        e0, e1, ec = p1 - p0, p2 - p0, closest - p0
        d00 = np.einsum("ij,ij->i", e0, e0)
        d01 = np.einsum("ij,ij->i", e0, e1)
        d11 = np.einsum("ij,ij->i", e1, e1)
        d20 = np.einsum("ij,ij->i", ec, e0)
        d21 = np.einsum("ij,ij->i", ec, e1)
        denom = d00 * d11 - d01 * d01
        safe = np.where(denom > 0.0, denom, 1.0)
        bary1 = (d11 * d20 - d01 * d21) / safe
        bary2 = (d00 * d21 - d01 * d20) / safe
        bary = np.stack([1.0 - bary1 - bary2, bary1, bary2], axis=1)
        # Degenerate (zero-area) faces: fall back to the nearest corner.
        degenerate = denom <= 0.0
        if np.any(degenerate):
            corner_d = np.stack(
                [np.linalg.norm(closest - p, axis=1) for p in (p0, p1, p2)], axis=1
            )
            bary[degenerate] = 0.0
            bary[degenerate, np.argmin(corner_d[degenerate], axis=1)] = 1.0

        on_zero = bary < _BARY_EPS
        n_zero = on_zero.sum(axis=1)
        normals = self._face_normals[face_ids].copy()
        on_edge = n_zero == 1
        if np.any(on_edge):
            local_edge = np.argmax(on_zero[on_edge], axis=1)  # opposite the zero coordinate
            normals[on_edge] = self._face_edge_normals[face_ids[on_edge], local_edge]
        on_vertex = n_zero >= 2
        if np.any(on_vertex):
            corner = np.argmax(bary[on_vertex], axis=1)
            normals[on_vertex] = self._vertex_normals[tri_vertices[on_vertex, corner]]
        side = np.einsum("ij,ij->i", points - closest, normals)
        return np.where(side >= 0.0, 1.0, -1.0)

    def query(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Signed distance, closest face and closest surface point.

        Parameters
        ----------
        points : (n, 3) float, metres

        Returns
        -------
        sdf : (n,) float64, metres, negative inside
        face_ids : (n,) int64, index of the closest face
        closest : (n, 3) float64, metres, closest point on the surface
        """
        p = as_points(points)
        n = len(p)
        sdf = np.empty(n)
        face_ids = np.empty(n, dtype=np.int64)
        closest = np.empty((n, 3))
        for start in range(0, n, _CHUNK):
            chunk = p[start : start + _CHUNK]
            sq, ids, c = self._tree.squared_distance(self.vertices, self.faces, chunk)
            dist = np.sqrt(np.maximum(sq, 0.0))
            if self.sign_type == "pseudonormal":
                sign = self._pseudonormal_sign(chunk, ids, c)
            else:
                winding = igl.winding_number(self.vertices, self.faces, chunk)
                sign = np.where(winding > 0.5, -1.0, 1.0)
            end = start + len(chunk)
            sdf[start:end] = sign * dist
            face_ids[start:end] = ids
            closest[start:end] = c
        return sdf, face_ids, closest

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of ``points`` (n, 3) metres -> (n,) float64 metres."""
        return self.query(points)[0]


def signed_distance(
    points: np.ndarray,
    vertices: np.ndarray,
    faces: np.ndarray,
    sign_type: SignType = "pseudonormal",
) -> np.ndarray:
    """Exact signed distance from points to a triangle mesh.

    Parameters
    ----------
    points : (n, 3) float, metres
    vertices : (v, 3) float, metres
    faces : (f, 3) int, outward-oriented triangles
    sign_type : {"pseudonormal", "winding_number"}
        ``"pseudonormal"`` needs a watertight, consistently oriented mesh;
        ``"winding_number"`` tolerates holes.

    Returns
    -------
    (n,) float64, metres; negative inside, positive outside.
    """
    return MeshSDF(vertices, faces, sign_type)(points)


def closest_surface(
    points: np.ndarray,
    vertices: np.ndarray,
    faces: np.ndarray,
    sign_type: SignType = "pseudonormal",
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Signed distance, closest face and closest point on a triangle mesh.

    Parameters
    ----------
    points : (n, 3) float, metres
    vertices : (v, 3) float, metres
    faces : (f, 3) int
    sign_type : {"pseudonormal", "winding_number"}

    Returns
    -------
    sdf : (n,) float64, metres, negative inside
    face_ids : (n,) int64
    closest : (n, 3) float64, metres
    """
    return MeshSDF(vertices, faces, sign_type).query(points)


class SDFGrid:
    """A signed distance field sampled on a regular grid, evaluated in torch.

    Evaluation is trilinear interpolation and is differentiable with respect
    to the query points. Outside the grid box the value is the distance from
    the point to the box plus the interpolated value at the nearest point of
    the box, so it keeps growing away from the object and its gradient points
    away from the box (gradient descent brings points back).

    Parameters
    ----------
    values : (X, Y, Z) tensor
        ``values[i, j, k]`` is the SDF (metres) at
        ``origin + spacing * (i, j, k)``. Each dimension must be >= 2.
    origin : (3,) array-like, metres
        Position of sample ``[0, 0, 0]``.
    spacing : float, metres
        Distance between neighbouring samples (isotropic).

    Attributes
    ----------
    values : (X, Y, Z) torch.Tensor
    origin : (3,) torch.Tensor, metres
    spacing : float, metres
    """

    def __init__(
        self, values: torch.Tensor, origin: torch.Tensor | np.ndarray, spacing: float
    ) -> None:
        values = torch.as_tensor(values)
        if values.ndim != 3 or min(values.shape) < 2:
            raise ValueError(f"values must have shape (X, Y, Z) with each >= 2, got {values.shape}")
        if not values.is_floating_point():
            values = values.to(torch.get_default_dtype())
        if not bool(torch.isfinite(values).all()):
            raise ValueError("values contains NaN or infinite entries")
        origin_t = torch.as_tensor(origin, dtype=values.dtype, device=values.device).reshape(-1)
        if origin_t.shape != (3,):
            raise ValueError(f"origin must have shape (3,), got {tuple(origin_t.shape)}")
        spacing = float(spacing)
        if not spacing > 0.0 or not np.isfinite(spacing):
            raise ValueError(f"spacing must be a positive finite number, got {spacing}")
        self.values = values.contiguous()
        self.origin = origin_t
        self.spacing = spacing
        shape = torch.tensor(values.shape, dtype=values.dtype, device=values.device)
        self._upper = origin_t + (shape - 1) * spacing
        # grid_sample wants (N, C, D, H, W) with grid (x, y, z) indexing (W, H, D).
        self._volume = self.values.permute(2, 1, 0).contiguous()[None, None]
        # Affine map from metres to grid_sample's [-1, 1] coordinates.
        self._to_unit = 2.0 / ((shape - 1) * spacing)
        self._unit_bias = -origin_t * self._to_unit - 1.0

    @classmethod
    def from_mesh(
        cls,
        vertices: np.ndarray,
        faces: np.ndarray,
        resolution: int = 64,
        padding: float = 0.04,
        dtype: torch.dtype = torch.float32,
        sign_type: SignType = "pseudonormal",
    ) -> SDFGrid:
        """Sample a mesh's exact SDF on a grid over its bounding box + padding.

        Parameters
        ----------
        vertices : (v, 3) float, metres
        faces : (f, 3) int
        resolution : int
            Samples along the longest side of the padded box; the other sides
            get as many samples of the same (isotropic) spacing as they need.
        padding : float, metres
            Margin added on every side of the bounding box.
        dtype : torch.dtype
            Dtype of the stored values.
        sign_type : {"pseudonormal", "winding_number"}

        Returns
        -------
        SDFGrid
        """
        if int(resolution) < 2:
            raise ValueError(f"resolution must be >= 2, got {resolution}")
        if not padding >= 0.0:
            raise ValueError(f"padding must be >= 0 metres, got {padding}")
        mesh_sdf = MeshSDF(vertices, faces, sign_type)
        lower = mesh_sdf.vertices.min(axis=0) - padding
        upper = mesh_sdf.vertices.max(axis=0) + padding
        extent = upper - lower
        spacing = float(extent.max()) / (int(resolution) - 1)
        if spacing <= 0.0:
            raise ValueError("mesh is a single point and padding is 0: grid is empty")
        shape = np.maximum(np.ceil(extent / spacing - 1e-9).astype(np.int64) + 1, 2)
        # Centre the (slightly larger) grid on the padded box.
        origin = (lower + upper) / 2.0 - (shape - 1) * spacing / 2.0
        axes = [origin[d] + spacing * np.arange(shape[d]) for d in range(3)]
        grid_points = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        values = mesh_sdf(grid_points).reshape(tuple(shape))
        return cls(torch.as_tensor(values, dtype=dtype), torch.as_tensor(origin, dtype=dtype),
                   spacing)

    @property
    def shape(self) -> tuple[int, int, int]:
        """Number of samples along x, y, z."""
        return tuple(self.values.shape)  # type: ignore[return-value]

    @property
    def bounds(self) -> torch.Tensor:
        """(2, 3) tensor, metres: first and last sample positions."""
        return torch.stack([self.origin, self._upper])

    @property
    def dtype(self) -> torch.dtype:
        return self.values.dtype

    def to(
        self, dtype: torch.dtype | None = None, device: torch.device | str | None = None
    ) -> SDFGrid:
        """Return a copy with values and origin in ``dtype`` / on ``device``."""
        values = self.values.to(dtype=dtype or self.values.dtype, device=device)
        return SDFGrid(values, self.origin.to(dtype=values.dtype, device=values.device),
                       self.spacing)

    def __call__(self, points: torch.Tensor) -> torch.Tensor:
        """Interpolated signed distance at query points.

        Parameters
        ----------
        points : (..., 3) tensor, metres
            Converted to the grid's dtype.

        Returns
        -------
        (...) tensor, metres, negative inside; differentiable w.r.t. points.
        """
        points = torch.as_tensor(points)
        if points.shape[-1:] != (3,):
            raise ValueError(f"points must have shape (..., 3), got {tuple(points.shape)}")
        batch_shape = points.shape[:-1]
        p = points.reshape(-1, 3).to(dtype=self.values.dtype)

        inside_box = torch.clamp(p, min=self.origin, max=self._upper)
        # vector_norm's derivative at 0 is defined as 0 (points inside the box).
        outside = torch.linalg.vector_norm(p - inside_box, dim=-1)

        # grid_sample measured 2.5-5x faster than a manual 8-corner gather
        # (forward + backward, 1k-100k points, one CPU thread).
        normalised = torch.addcmul(self._unit_bias, inside_box, self._to_unit)
        value = torch.nn.functional.grid_sample(
            self._volume,
            normalised.view(1, 1, 1, -1, 3),
            mode="bilinear",
            padding_mode="border",
            align_corners=True,
        ).view(-1)
        return (value + outside).reshape(batch_shape)
